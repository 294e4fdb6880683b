"""Shared fixtures: the seed-0 city (generated once per run, cached on disk) and its paper scenario.

The suite also runs in parallel (``make test``: pytest-xdist, ``--dist loadgroup``). Each worker is
its own process with its own session fixtures, so what is expensive and shared between workers goes
through the disk, under a lock: the world cache (:func:`cached_world`) and :func:`run_once`, which
makes a result once per test run for every worker. How the tests are grouped onto the workers is in
:func:`pytest_collection_modifyitems` below.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import pickle
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from streetnavd.sim.city import World, WorldConfig, default_cache_dir, load_or_generate
from streetnavd.sim.map_gap import MapCapture
from streetnavd.sim.render_ahead import RENDER_AHEAD_ENV
from streetnavd.sim.scenarios import Scenario, build_scenario


@contextlib.contextmanager
def exclusive(lock_path: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``lock_path`` (created if missing): one process at a time."""
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def cached_world(config: WorldConfig, capture: MapCapture | None = None) -> World:
    """``load_or_generate`` with the cache entry locked: two workers that need the same world at
    the same time generate it once (the second waits, then loads it from the cache)."""
    name = config.cache_key() + ("" if capture is None else "-" + capture.gap)
    with contextlib.ExitStack() as stack:
        with contextlib.suppress(OSError):  # a cache we cannot write: nothing to share, nothing to lock
            stack.enter_context(exclusive(default_cache_dir() / f".lock-{name}"))
        return load_or_generate(config, capture=capture)


def run_once(tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[Path], dict]) -> tuple[Path, dict]:
    """``make(directory)`` once per test run, whichever worker asks first; the others wait and get
    the same directory and the same (JSON) result. Without xdist: once per session."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the run's own directory, shared by its workers
    out, done = root / name, root / f"{name}.json"
    with exclusive(root / f"{name}.lock"):
        if not done.exists():
            out.mkdir(exist_ok=True)
            done.write_text(json.dumps(make(out)))
        return out, json.loads(done.read_text())


@pytest.fixture(scope="session")
def world0() -> World:
    return cached_world(WorldConfig(seed=0))


@pytest.fixture(scope="session")
def paper(world0: World, tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    """The paper scenario over ``world0``, built (5 s) and written once per run; the other workers
    load it (without the world, which each has as ``world0``)."""

    def build(out: Path) -> dict:
        scenario = build_scenario("paper", 0, out_dir=out, world=world0)
        (out / "scenario.pickle").write_bytes(pickle.dumps(dataclasses.replace(scenario, world=None)))
        return {}

    out, _ = run_once(tmp_path_factory, "paper", build)
    built = pickle.loads((out / "scenario.pickle").read_bytes())  # our own file, written just above
    return dataclasses.replace(built, world=world0)


# ====================================================================== parallel runs (pytest-xdist)

#: Handed out second (see below): a slow file whose world (seed 7) no other test needs.
SECOND_GROUP = "tests/unit/test_landmark_uniqueness.py"


def pytest_configure(config: pytest.Config) -> None:
    """With as many xdist workers as cores no core is free for a flight's render-ahead process
    (streetnavd.sim.render_ahead): each flight renders in line, the same frames, less CPU."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if workers >= (os.cpu_count() or 1):
        os.environ.setdefault(RENDER_AHEAD_ENV, "0")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``--dist loadgroup`` (what ``make test`` runs): keep each test file on one worker, in
    its own order, so module fixtures (a closed-loop flight, a renderer whose frames depend on the
    tests before) are made once, as in a serial run; a test that shares nothing with its file can
    be given a group of its own with ``@pytest.mark.xdist_group(...)``. Groups holding ``slow``
    tests are handed out first (longest first is what keeps both workers busy to the end); with
    ``--no-loadscope-reorder`` xdist keeps this order. A serial run is left as collected."""
    if not getattr(config.option, "loadgroup", False):
        return
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))

    def group(item: pytest.Item) -> str:  # as xdist names it (xdist/remote.py)
        return "_".join(sorted({str(m.args[0] if m.args else m.kwargs.get("name", "default"))
                                for m in item.iter_markers("xdist_group")}))

    has_slow = {group(i) for i in items if i.get_closest_marker("slow") is not None}
    first = {}
    for k, item in enumerate(items):
        first.setdefault(group(item), k)
    order = sorted(first, key=lambda g: (g not in has_slow, first[g]))
    # The first two groups start at once, one on each worker. With an empty cache (a clean CI run)
    # the first (the closed-loop flight) generates the seed-0 world and builds the paper scenario,
    # and a second group that needed them too would wait for both (14 s); SECOND_GROUP generates a
    # world of its own meanwhile.
    if SECOND_GROUP in has_slow and len(order) > 2:
        order.remove(SECOND_GROUP)
        order.insert(1, SECOND_GROUP)
    rank = {g: k for k, g in enumerate(order)}
    items.sort(key=lambda i: rank[group(i)])
