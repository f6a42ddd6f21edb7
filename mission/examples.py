"""The shipped missions of the paper's experiments (Section V-C-2) and the planar L-Corridor.

Each lives in ``mission/data/NAME.json``; the JSON file is the source of truth and passes
:func:`mission.schema.parse_mission`. Layouts are described in ``docs/missions.md``.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

from mission.schema import Mission, MissionError, load_mission, parse_mission

EXAMPLES: dict[str, str] = {
    "3-window": "east to west through three small windows at different heights (Fig. 1)",
    "s-maze": "floor in the south-east corner to the air in the north-west, through an S corridor (Fig. 7)",
    "l-corridor": "the planar disc robot of V-B-1 along an L-shaped corridor (2-D)",
    "crossing-traffic": "west to east across two shuttling spheres and a sliding door (moving obstacles)",
    # planned where a real autopilot's own estimate puts the vehicle: its local origin (home) is the
    # world's, and the goal's 1 m tolerance holds a GPS-grade estimate's 3 sigma
    "open-field": "up from the vehicle's home and 4 m east, 4 m north, for an autopilot's own estimate",
}


def example_names() -> list[str]:
    return list(EXAMPLES)


def example_text(name: str) -> str:
    """The shipped JSON text of mission ``name``; raises KeyError naming the known missions."""
    if name not in EXAMPLES:
        raise KeyError(f"no shipped mission {name!r}; known: {', '.join(EXAMPLES)}")
    return resources.files("mission").joinpath("data", f"{name}.json").read_text(encoding="utf-8")


def example_mission(name: str) -> dict[str, Any]:
    """Shipped mission ``name`` as a JSON-ready dict."""
    return json.loads(example_text(name))


def load_example(name: str) -> Mission:
    """Shipped mission ``name``, parsed and checked (raises MissionError if it ever stops validating)."""
    mission, problems = parse_mission(example_text(name))
    if mission is None:
        raise MissionError(problems, f"shipped mission {name}")
    return mission


def resolve_mission(name_or_file: str) -> tuple[Mission, dict[str, Any]]:
    """A shipped example by name, or a mission file."""
    if name_or_file in example_names():
        data = example_mission(name_or_file)
        mission, problems = parse_mission(data)
        if mission is None:
            raise MissionError(problems, name_or_file)
        return mission, data
    path = Path(name_or_file)
    if not path.exists():
        shipped = ", ".join(example_names())
        problem = f"no shipped mission called {name_or_file!r} (shipped: {shipped}) and no such file"
        raise MissionError([problem], name_or_file)
    mission = load_mission(path)
    return mission, mission.to_dict()
