"""Deployment files: the systemd unit (systemd-analyze), the Dockerfiles (hadolint), docker-compose.yml.

There is no Docker engine here, so the compose file is checked as data: services, images or
builds, ports, volumes, the parameter file it mounts, and that the pieces agree with each other
(the config it mounts, the SITL port streetnavd connects to, SITL's home and the mission).
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "streetnavd.service"
COMPOSE = ROOT / "docker-compose.yml"
DOCKERFILES = [ROOT / "Dockerfile", ROOT / "deploy" / "sitl" / "Dockerfile"]
UNIT_EXEC = "/opt/streetnavd/bin/streetnavd"
MAX_EXPOSURE = 3.0


def _tool(name: str) -> str:
    path = shutil.which(name) or (str(Path(sys.executable).parent / name)
                                  if (Path(sys.executable).parent / name).exists() else None)
    if path is None:
        pytest.skip(f"{name} is not installed")
    return path


def _unit_directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key, []).append(value)
    return out


def _installed_unit(tmp_path: Path) -> Path:
    """The unit with ExecStart pointing at this checkout's console script (verify checks it exists)."""
    script = Path(sys.executable).parent / "streetnavd"
    assert script.exists(), f"the console script {script} is missing: pip install -e ."
    unit = tmp_path / "streetnavd.service"
    unit.write_text(UNIT.read_text().replace(f"ExecStart={UNIT_EXEC} ", f"ExecStart={script} "))
    return unit


# ------------------------------------------------------------------------------- systemd


def test_unit_declares_notify_watchdog_restart_identity_and_hardening():
    d = _unit_directives()
    one = {k: v[-1] for k, v in d.items()}
    assert one["Type"] == "notify"
    assert one["NotifyAccess"] == "main"
    assert float(one["WatchdogSec"].rstrip("s")) >= 2.0
    assert one["Restart"] == "on-failure"
    assert one["DynamicUser"] == "yes"
    assert one["StateDirectory"] == one["LogsDirectory"] == "streetnavd"
    for key, value in {"NoNewPrivileges": "yes", "ProtectSystem": "strict", "PrivateTmp": "yes",
                       "ProtectHome": "yes", "RestrictSUIDSGID": "yes", "LockPersonality": "yes"}.items():
        assert one[key] == value, key
    assert set(one["SupplementaryGroups"].split()) == {"video", "dialout"}
    # The console script pip creates in the venv the docs install to (pyproject: [project.scripts]).
    assert one["ExecStart"].split()[:2] == [UNIT_EXEC, "run"]
    assert 'streetnavd = "streetnavd.cli:main"' in (ROOT / "pyproject.toml").read_text()
    assert "ExecStop" not in d  # nothing to name wrongly: SIGTERM stops the daemon
    # The unit's config paths are those the daemon's systemd config uses.
    cfg = yaml.safe_load((ROOT / "config" / "raspberry-pi.yaml").read_text())
    assert cfg["logging"]["dir"] == "/var/log/streetnavd" and cfg["state_dir"] == "/var/lib/streetnavd"


def test_systemd_analyze_verify_passes(tmp_path):
    tool = _tool("systemd-analyze")
    unit = _installed_unit(tmp_path)
    r = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stderr
    ours = [line for line in r.stderr.splitlines() if "streetnavd.service" in line]
    assert ours == [], ours  # no unknown keys, bad values or missing executables


def test_systemd_analyze_security_exposure_is_at_most_3(tmp_path):
    tool = _tool("systemd-analyze")
    unit = _installed_unit(tmp_path)
    r = subprocess.run([tool, "security", "--offline=yes", str(unit)], capture_output=True, text=True, timeout=60,
                       check=False)
    m = re.search(r"Overall exposure level for streetnavd\.service: ([0-9.]+)", r.stdout)
    assert m, r.stdout + r.stderr
    exposure = float(m.group(1))
    print(f"systemd-analyze security exposure: {exposure}")
    assert exposure <= MAX_EXPOSURE


# ------------------------------------------------------------------------------- Dockerfiles


@pytest.mark.parametrize("dockerfile", DOCKERFILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_hadolint_reports_no_errors(dockerfile):
    import json

    tool = _tool("hadolint")
    r = subprocess.run([tool, "--no-color", "-f", "json", str(dockerfile)], capture_output=True, text=True,
                       timeout=60, check=False)
    findings = json.loads(r.stdout or "[]")
    assert [f for f in findings if f["level"] == "error"] == []
    assert findings == [], findings  # warnings too: the files are clean, keep them so


def test_runtime_image_is_non_root_with_a_healthcheck_and_the_units_console_script():
    text = (ROOT / "Dockerfile").read_text()
    users = re.findall(r"^USER\s+(\S+)", text, re.M)
    assert users and users[-1].split(":")[0] not in ("0", "root")
    assert re.search(r"^HEALTHCHECK .*CMD", text, re.M | re.S)
    assert "python -m venv /opt/streetnavd" in text and "PATH=/opt/streetnavd/bin" in text
    assert UNIT_EXEC.rsplit("/bin/", 1)[0] == "/opt/streetnavd"
    assert "apt-get" not in text  # runtime dependencies come from the wheels only
    # The health check's module and file are the ones the daemon writes.
    from streetnavd.commands.run import HEALTH_FILE_ENV

    assert f"{HEALTH_FILE_ENV}=/tmp/streetnavd.health" in text
    assert '"streetnavd.onboard.sdnotify", "health", "/tmp/streetnavd.health"' in text


# ------------------------------------------------------------------------------- docker compose


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _port(spec: str) -> tuple[str | None, int, int]:
    parts = str(spec).split(":")
    assert 2 <= len(parts) <= 3, spec
    ip = parts[0] if len(parts) == 3 else None
    host, container = int(parts[-2]), int(parts[-1].split("/")[0])
    assert 0 < host < 65536 and 0 < container < 65536
    return ip, host, container


def _param_file(path: Path) -> dict[str, float]:
    params = {}
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        # ArduPilot/MAVProxy/Mission Planner format: NAME VALUE and nothing else on the line.
        assert len(parts) == 2 and re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", parts[0]), line
        params[parts[0]] = float(parts[1])
    return params


def test_compose_services_have_images_or_builds_that_exist(compose):
    services = compose["services"]
    assert {"sitl", "world", "streetnavd"} <= set(services)
    for name, svc in services.items():
        assert "image" in svc or "build" in svc, name
        build = svc.get("build")
        if build is not None:
            ctx = build if isinstance(build, str) else build["context"]
            dockerfile = "Dockerfile" if isinstance(build, str) else build.get("dockerfile", "Dockerfile")
            assert (ROOT / ctx / dockerfile).is_file(), f"{name}: {ctx}/{dockerfile}"
        for dep in svc.get("depends_on", {}):
            assert dep in services, f"{name} depends on unknown {dep}"
    assert services["streetnavd"]["depends_on"]["world"]["condition"] == "service_completed_successfully"


def test_compose_ports_and_volumes(compose):
    services, declared = compose["services"], set(compose.get("volumes") or {})
    published = {}
    for name, svc in services.items():
        for spec in svc.get("ports", []):
            ip, host, container = _port(spec)
            assert host not in published, f"host port {host} twice"
            published[host] = (name, ip, container)
        for vol in svc.get("volumes", []):
            source, target = vol.split(":")[:2]
            assert target.startswith("/"), vol
            if source.startswith((".", "/")):
                assert (ROOT / source).exists(), f"{name}: bind mount {source} does not exist"
            else:
                assert source in declared, f"{name}: volume {source} is not declared"
    # A ground station reaches SITL's SERIAL1, on this machine only.
    assert published[5762] == ("sitl", "127.0.0.1", 5762)


def test_compose_sitl_parameter_file_is_mounted_and_sets_gps_denied_external_navigation(compose):
    sitl = compose["services"]["sitl"]
    mounts = dict(v.split(":")[:2] for v in sitl["volumes"])
    source = next(s for s, t in mounts.items() if t.endswith(".parm"))
    path = ROOT / source
    assert path.is_file()
    params = _param_file(path)
    assert params["GPS1_TYPE"] == 0
    assert params["VISO_TYPE"] in (1, 3)
    assert params["EK3_SRC1_POSXY"] == 6  # ExternalNav
    assert params["EK3_SRC1_VELXY"] in (0, 6)
    assert params["EK3_SRC1_POSZ"] in (1, 6)
    assert params["EK3_SRC1_VELZ"] == 0  # its default (GPS) blocks arming without GPS
    assert params["EK3_SRC1_YAW"] in (1, 6)
    # SITL loads the mounted file: the --defaults list names the mount target.
    cmd = sitl["command"]
    defaults = cmd[cmd.index("--defaults") + 1].split(",")
    assert mounts[source] in defaults
    assert "/opt/sitl/streetnavd-sitl.parm" in (ROOT / "deploy" / "sitl" / "Dockerfile").read_text()


def test_compose_streetnavd_runs_a_valid_config_against_sitl_serial0(compose, capsys):
    from streetnavd.commands.config import check

    svc = compose["services"]["streetnavd"]
    cmd = svc["command"]
    assert cmd[0] == "run"
    config_in_container = cmd[cmd.index("--config") + 1]
    mounts = {t: s for s, t in (v.split(":")[:2] for v in svc["volumes"])}
    config_src = ROOT / mounts[config_in_container]
    assert check(config_src) == 0, capsys.readouterr().err
    cfg = yaml.safe_load(config_src.read_text())
    assert cfg["camera"]["source"] == "sim"
    scheme, host, port = cmd[cmd.index("--mavlink") + 1].split(":")
    assert (scheme, host, int(port)) == ("tcp", "sitl", 5760)  # SERIAL0: SITL waits for it
    # The mission the config names is the one the world service writes, on the shared volume.
    world = compose["services"]["world"]
    out = world["command"][world["command"].index("--out") + 1]
    assert cfg["mission"] == f"{out}/scenario/mission.yaml"
    state_target = {t: s for s, t in (v.split(":")[:2] for v in world["volumes"])}
    assert any(out.startswith(t) and s in mounts.values() for t, s in state_target.items())
    # Logs go to the directory the image gives the daemon user.
    assert "/var/log/streetnavd" in mounts and cfg["logging"]["dir"] == "/var/log/streetnavd"


def test_compose_sitl_home_is_the_missions_origin_and_start_heading(compose, paper):
    cmd = compose["services"]["sitl"]["command"]
    lat, lon, alt, heading = (float(x) for x in cmd[cmd.index("--home") + 1].split(","))
    o = paper.mission.origin
    assert (lat, lon, alt) == pytest.approx((o.lat_deg, o.lon_deg, o.alt_m))
    start_deg = math.degrees(paper.mission.start_yaw_rad) % 360.0
    assert heading == pytest.approx(start_deg, abs=0.05)
    assert f'"--home", "{cmd[cmd.index("--home") + 1]}"' in (ROOT / "deploy" / "sitl" / "Dockerfile").read_text()
