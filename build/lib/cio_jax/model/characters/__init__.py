"""Our own characters: MJCF files beside this module and their `CharacterSpec`s."""

from __future__ import annotations

import pathlib

from cio_jax.model.character import CharacterSpec, ContactPoint

_HERE = pathlib.Path(__file__).parent


def _foot(side: str) -> tuple[ContactPoint, ...]:
    return tuple(
        ContactPoint(name=f"{p}_{side}", site=f"{p}_{side}")
        for p in ("heel_in", "heel_out", "toe_in", "toe_out")
    )


BIPED = CharacterSpec(
    xml=str(_HERE / "biped.xml"),
    root_joints=("root",),
    contact_points=_foot("l") + _foot("r"),
    friction=1.0,
    goal_space="horizontal",
)

SWIMMER = CharacterSpec(
    xml=str(_HERE / "swimmer.xml"),
    root_joints=("root",),
    fluid_geoms=("fin_fl", "fin_fr", "fin_bl", "fin_br"),
    medium_density=1000.0,
    goal_space="3d",
    # "body" (zero gravity: no preferred direction) is available; with it the joint method
    # diverged at N = 48 (README), so the default stays the world's axes
    policy_frame="goal",
)

SPECS: dict[str, CharacterSpec] = {"biped": BIPED, "swimmer": SWIMMER}


def spec_by_name(name: str) -> CharacterSpec:
    """The spec of one of our characters; raises with the known names otherwise."""
    try:
        return SPECS[name]
    except KeyError:
        raise ValueError(f"character: unknown {name!r}; known characters are {sorted(SPECS)}") from None
