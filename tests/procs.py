"""Process-tree helpers of the tests, read from /proc (Linux)."""
from __future__ import annotations

from pathlib import Path


def descendants(pid: int) -> dict[int, str]:
    """Live (non-zombie) direct and indirect children of ``pid``: pid -> command line."""
    parents: dict[int, int] = {}
    cmds: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if fields[0] != "Z":
            parents[int(entry.name)] = int(fields[1])
            cmds[int(entry.name)] = cmd
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - found
        found |= frontier
    return {p: cmds[p] for p in found}


def gone(pid: int) -> bool:
    """True when ``pid`` has ended (no such process, or a zombie)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rfind(")") + 2:].split()[0] == "Z"


def plant_child(pid: int) -> int:
    """The one `rig plant` process under ``pid`` (its other child is the log writer)."""
    plants = [p for p, cmd in descendants(pid).items() if "rig.plant.process plant" in cmd]
    assert len(plants) == 1, plants
    return plants[0]
