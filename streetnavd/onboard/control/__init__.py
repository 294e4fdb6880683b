"""The daemon's local control socket (docs/control.md).

One module per job: :mod:`.protocol` (line-delimited JSON framing and limits), :mod:`.peercred`
(who is on the other end: SO_PEERCRED / SO_PEERGROUPS), :mod:`.paths` (where the socket lives),
:mod:`.store` (the uploaded mission, stored atomically in the state directory), :mod:`.bundle`
(a mission file and its templates as one upload request), :mod:`.server` (the asyncio unix
server), :mod:`.service` (what each request does to the running daemon), :mod:`.client` (the
blocking client the ``streetnavd mission`` commands use) and :mod:`.push` (the MAVLink mission
protocol towards the autopilot).
"""
