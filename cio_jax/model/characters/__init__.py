"""Our own characters: MJCF files beside this module and their `CharacterSpec`s, and
characters described by a YAML file (`load_spec_file`), so that a model nobody here wrote
runs from the command line alone: `cio-optimize character=path/to/spec.yaml`.

The YAML file's keys are `CharacterSpec`'s fields plus `kind`:

    xml: model.xml                 # relative to the YAML file, or absolute
    root_joints: [root]
    contact_points:                # mappings with ContactPoint's fields
      - {name: left_toe, geom: left_foot, pos: [0.1, 0, -0.02]}
    timestep: 0.05                 # the optimisation step (s); the model's own is overridden
    start_pose: stand              # reference (default: the keyframe or qpos0) | stand (the stance nearest it)
    kind: walker                   # walker | swimmer | flyer: which experiment's weights and criteria

`kind` also sets the default `goal_space` (walker: horizontal, swimmer and flyer: 3d) and,
for flyers, `max_goal_elevation_deg` (30).
"""

from __future__ import annotations

import dataclasses
import pathlib

from cio_jax.model.character import CharacterSpec, ContactPoint, SpecError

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
)


def _armed_biped(name: str) -> CharacterSpec:
    """The biped's feet and contact points on one of the armed bipeds (biped_large,
    biped_small, biped_wide: their MJCF files say how they differ)."""
    return dataclasses.replace(BIPED, xml=str(_HERE / f"{name}.xml"))


def _quadruped(name: str) -> CharacterSpec:
    """A four-legged walker: the biped's settings, one contact site at the bottom of each foot."""
    feet = tuple(ContactPoint(name=f"foot_{leg}", site=f"foot_{leg}") for leg in ("fl", "fr", "hl", "hr"))
    return dataclasses.replace(BIPED, xml=str(_HERE / f"{name}.xml"), contact_points=feet)


BIRD = CharacterSpec(
    xml=str(_HERE / "bird.xml"),
    root_joints=("root",),
    fluid_geoms=("arm_l", "hand_l", "arm_r", "hand_r"),
    medium_density=1.2,
    goal_space="3d",
    max_goal_elevation_deg=30.0,  # no goal more than 0.5 m below the start (the flyers' criterion)
)

SPECS: dict[str, CharacterSpec] = {
    "biped": BIPED,
    "swimmer": SWIMMER,
    "bird": BIRD,
    **{name: _armed_biped(name) for name in ("biped_large", "biped_small", "biped_wide")},
    **{name: _quadruped(name) for name in ("dog", "spider")},
}

# kind of character → the experiment whose weights and criteria apply (experiments/experiment/)
KINDS = {"walker": "biped", "swimmer": "swimmer", "flyer": "bird"}
# what a spec file's kind sets unless the file says otherwise
_KIND_DEFAULTS = {"walker": {"goal_space": "horizontal"}, "swimmer": {"goal_space": "3d"},
                  "flyer": {"goal_space": "3d", "max_goal_elevation_deg": BIRD.max_goal_elevation_deg}}


def is_spec_file(name: str) -> bool:
    return str(name).endswith((".yaml", ".yml"))


def _read_yaml(path: pathlib.Path) -> dict:
    import yaml

    if not path.is_file():
        raise SpecError(f"character: no spec file {str(path)!r}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise SpecError(f"character: {str(path)!r} is not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise SpecError(f"character: {str(path)!r} must hold a mapping of CharacterSpec fields, got {data!r}")
    return data


def spec_kind(path) -> str:
    """The `kind` of a spec file (walker, swimmer or flyer)."""
    kind = _read_yaml(pathlib.Path(path).expanduser()).get("kind")
    if kind not in KINDS:
        raise SpecError(f"kind: must be one of {sorted(KINDS)} (which weights and criteria apply), got {kind!r}")
    return kind


def load_spec_file(path) -> CharacterSpec:
    """The `CharacterSpec` a YAML file describes (see the module docstring)."""
    path = pathlib.Path(path).expanduser().resolve()
    data = dict(_read_yaml(path))
    kind = spec_kind(path)
    data.pop("kind")
    fields = {f.name for f in dataclasses.fields(CharacterSpec)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise SpecError(f"character ({path.name}): unknown keys {unknown}; allowed: {sorted(fields | {'kind'})}")
    if "xml" not in data or "root_joints" not in data:
        raise SpecError(f"character ({path.name}): xml and root_joints are required")
    xml = pathlib.Path(str(data["xml"])).expanduser()
    data["xml"] = str(xml if xml.is_absolute() else path.parent / xml)
    points = []
    cp_fields = {f.name for f in dataclasses.fields(ContactPoint)}
    for i, cp in enumerate(data.get("contact_points") or []):
        if not isinstance(cp, dict) or "name" not in cp or set(cp) - cp_fields:
            raise SpecError(f"contact_points[{i}]: must be a mapping with name and one of site, body or geom "
                            f"(fields {sorted(cp_fields)}), got {cp!r}")
        if "pos" in cp:
            cp = {**cp, "pos": tuple(float(x) for x in cp["pos"])}
        points.append(ContactPoint(**cp))
    data["contact_points"] = tuple(points)
    for key in ("root_joints", "actuated_joints", "fluid_geoms"):
        if data.get(key) is not None:
            value = data[key]
            data[key] = (value,) if isinstance(value, str) else tuple(value)
    for key, value in _KIND_DEFAULTS[kind].items():
        data.setdefault(key, value)
    return CharacterSpec(**data)


def spec_by_name(name: str) -> CharacterSpec:
    """The spec of one of our characters, or of a spec file (`*.yaml`); raises with the
    known names otherwise."""
    if is_spec_file(name):
        return load_spec_file(name)
    try:
        return SPECS[name]
    except KeyError:
        raise ValueError(f"character: unknown {name!r}; known characters are {sorted(SPECS)}, "
                         f"or a spec file path/to/spec.yaml") from None
