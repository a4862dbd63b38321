"""Characters: an MJCF model plus a `CharacterSpec` naming its root, actuated joints,
candidate contact points and fluid segments.

`load_character(spec)` validates the spec against the model and returns a `Character`:
the MuJoCo model, its MJX twin (with MJX's own contacts disabled: contact forces are our
optimisation variables), and static index tables.

Notation: `nq` position coordinates, `nv` degrees of freedom (tangent size), `C` contact
points, `G` fluid segments. A `Character` is static (hashed by identity), so jitted
functions close over it or take it as a static argument.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import logging
import pathlib
from typing import Literal

import mujoco
import numpy as np

# MJX prints optional-backend notices ("Failed to import warp") when imported: keep them off
# the terminal, in the `mujoco` logger (the CLI writes it to <run dir>/libraries.log).
with contextlib.redirect_stdout(io.StringIO()) as _notices:
    from mujoco import mjx
if _notices.getvalue().strip():
    logging.getLogger("mujoco").info(_notices.getvalue().strip())

GoalSpace = Literal["horizontal", "3d"]
_PLURAL = {"body": "bodies"}


class SpecError(ValueError):
    """A `CharacterSpec` does not fit its MJCF model."""


class ModelOptionWarning(UserWarning):
    """`load_character` replaced one of the model's own options (its time step, its
    integrator), or left out a part that does nothing (a fixed tendon without effect)."""


@dataclasses.dataclass(frozen=True)
class ContactPoint:
    """A candidate contact point: a named site, or a point fixed in a named body or geom.

    Exactly one of `site`, `body` or `geom` is given; `pos` is the point in the body's frame
    (with `body`) or in the geom's own frame (with `geom`), ignored for sites. Published
    models often name only their feet's geoms. A geom's frame is where MuJoCo compiles it:
    a capsule or cylinder written with `fromto` has its origin at the midpoint and its z
    axis along the segment, so its two ends are (0, 0, ±h), h = half the segment's length
    (`size[1]`), and the tips of a capsule's caps a radius further, (0, 0, ±(h + r)). Which
    sign is the `to` end depends on the segment's direction: MuJoCo turns z onto it by
    the shortest rotation and keeps the body's own axes for a segment along ±z, so a shin
    written `fromto="0 0 0 0 0 -0.4"` has its foot end at (0, 0, −0.2) (check with
    `model.geom_quat`, or name the point in the body's frame with `body=`).
    """

    name: str
    site: str | None = None
    body: str | None = None
    geom: str | None = None
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class CharacterSpec:
    """What the optimiser needs to know about an MJCF model.

    Attributes:
      xml: path of the MJCF file.
      root_joints: the unactuated root: one free joint (3D), or the slide/hinge joints of a
        planar root. Forces needed on these dofs are physics violations ("root force").
      actuated_joints: joints driven by torques; `None` means every non-root joint.
      contact_points: candidate end-effectors on which the ground may push.
      fluid_geoms: box geoms that feel lift and drag (flat plates, normal = thinnest axis).
      medium_density: kg/m³ of the surrounding fluid (1000 water, 1.2 air, 0 none).
      friction: Coulomb friction coefficient of the ground.
      goal_space: "horizontal" (walkers: goals in the ground plane) or "3d" (swimmers, flyers).
      max_goal_elevation_deg: 3D goals only: the largest angle of a goal's direction above or
        below the horizontal (90: anywhere on the sphere; flyers 30, so that no goal lies more
        than half the goal distance below the start).
      keyframe: name of the reference (standing) keyframe; `None` uses `qpos0`.
      start_pose: "reference" (the keyframe's pose, or `qpos0`: the start of every task) or
        "stand" (the standing pose nearest it, `standing.py`: contact points on the ground,
        the rest clear of it, the root upright; for published models whose reference pose
        is no stance). A note says what "stand" did.
      timestep: Δt (s) of the optimisation and of the execution. It replaces the model's
        own `opt.timestep` (a note says so when they differ: published models often step
        at 2–10 ms, while the method's trajectories are T steps of 50 ms).
    """

    xml: str
    root_joints: tuple[str, ...]
    actuated_joints: tuple[str, ...] | None = None
    contact_points: tuple[ContactPoint, ...] = ()
    fluid_geoms: tuple[str, ...] = ()
    medium_density: float = 0.0
    friction: float = 1.0
    goal_space: GoalSpace = "horizontal"
    max_goal_elevation_deg: float = 90.0
    keyframe: str | None = None
    start_pose: str = "reference"
    timestep: float = 0.05


@dataclasses.dataclass(frozen=True, eq=False)
class Character:
    """A loaded, validated character. Arrays are NumPy (static index tables)."""

    spec: CharacterSpec
    name: str
    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    reference_qpos: np.ndarray  # [nq] the start pose: the keyframe's (or qpos0), or the stance nearest it
    root_body: int
    root_dofs: np.ndarray  # [6] (free) or [k] (planar)
    actuated_dofs: np.ndarray
    passive_dofs: np.ndarray  # neither root nor actuated: must be force-free too
    contact_body: np.ndarray  # [C]
    contact_local_pos: np.ndarray  # [C, 3]
    fluid_geom: np.ndarray  # [G]
    limited_qpos: np.ndarray  # qpos addresses of limited hinge/slide joints
    limited_range: np.ndarray  # [L, 2]
    total_mass: float
    standing_height: float  # root body height in the reference pose
    length_scale: float  # h in the torque unit m g h: standing height, or half the model extent if floating
    notes: tuple[str, ...] = ()  # model options the loader overrode, parts it left out, the start pose (the CLIs print them)

    @property
    def nq(self) -> int:
        return int(self.mj_model.nq)

    @property
    def nv(self) -> int:
        return int(self.mj_model.nv)

    @property
    def n_contacts(self) -> int:
        return int(self.contact_body.shape[0])

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep)

    @property
    def contact_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.spec.contact_points)


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def _lookup(model, obj, count, name, field, kind) -> int:
    idx = mujoco.mj_name2id(model, obj, name)
    if idx < 0:
        known = [n for n in _names(model, obj, count) if n]
        raise SpecError(
            f"{field}: unknown {kind} {name!r}; the model's {_PLURAL.get(kind, kind + 's')} are {known}"
        )
    return idx


def load_character(spec: CharacterSpec, timestep: float | None = None) -> Character:
    """Load and validate `spec`; `timestep` (s) overrides `spec.timestep`. Overridden
    model options, and fixed tendons that do nothing (left out), are listed in
    `Character.notes` and issued as `ModelOptionWarning`s; model features the inverse
    dynamics does not implement are refused (`SpecError`, naming them)."""
    import warnings

    path = pathlib.Path(spec.xml)
    if not path.is_file():
        raise SpecError(f"xml: no MJCF file at {str(path)!r}")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:
        raise SpecError(f"xml: MuJoCo cannot load {str(path)!r}: {str(e).strip()}") from None
    step = spec.timestep if timestep is None else timestep
    if not (isinstance(step, (int, float)) and np.isfinite(step) and step > 0):
        raise SpecError(f"timestep: must be a finite number > 0 seconds, got {step!r}")
    notes = []
    if abs(model.opt.timestep - step) > 1e-12:
        notes.append(f"the model's timestep {model.opt.timestep:g} s is replaced by the optimisation step {step:g} s")
        model.opt.timestep = step
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        name = mujoco.mjtIntegrator(model.opt.integrator).name.removeprefix("mjINT_")
        notes.append(f"the model's integrator {name} is replaced by semi-implicit Euler (the optimiser's "
                     f"discretisation)")
        model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    for note in notes:
        warnings.warn(f"{path.name}: {note}", ModelOptionWarning, stacklevel=2)
    if spec.medium_density < 0:
        raise SpecError(f"medium_density: must be >= 0 kg/m^3, got {spec.medium_density}")
    if not spec.friction > 0:
        raise SpecError(f"friction: must be > 0, got {spec.friction}")
    if spec.goal_space not in ("horizontal", "3d"):
        raise SpecError(f"goal_space: must be 'horizontal' or '3d', got {spec.goal_space!r}")
    if not 0 <= spec.max_goal_elevation_deg <= 90:
        raise SpecError(f"max_goal_elevation_deg: must be in [0, 90] degrees, got {spec.max_goal_elevation_deg}")
    if spec.start_pose not in ("reference", "stand"):
        raise SpecError(f"start_pose: must be 'reference' or 'stand', got {spec.start_pose!r}")
    if not spec.root_joints:
        raise SpecError("root_joints: name at least one joint (a free joint, or planar joints)")

    njnt = model.njnt
    root_ids = [
        _lookup(model, mujoco.mjtObj.mjOBJ_JOINT, njnt, n, "root_joints", "joint")
        for n in spec.root_joints
    ]
    types = [int(model.jnt_type[j]) for j in root_ids]
    if 0 in types and len(root_ids) > 1:
        raise SpecError("root_joints: a free joint must be the only root joint")
    if 1 in types:
        raise SpecError("root_joints: a ball joint cannot be a root; use a free joint")
    root_body = int(model.jnt_bodyid[root_ids[-1]])
    root_dofs = np.concatenate(
        [np.arange(model.jnt_dofadr[j], model.jnt_dofadr[j] + (6 if t == 0 else 1))
         for j, t in zip(root_ids, types)]
    ).astype(np.int32)

    non_root = [j for j in range(njnt) if j not in root_ids]
    free_elsewhere = [j for j in non_root if model.jnt_type[j] == 0]
    if free_elsewhere:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in free_elsewhere]
        raise SpecError(f"root_joints: the model has other free joints {names}; one character per model")
    if spec.actuated_joints is None:
        act_ids = non_root
    else:
        act_ids = [
            _lookup(model, mujoco.mjtObj.mjOBJ_JOINT, njnt, n, "actuated_joints", "joint")
            for n in spec.actuated_joints
        ]
        clash = [n for n, j in zip(spec.actuated_joints, act_ids) if j in root_ids]
        if clash:
            raise SpecError(f"actuated_joints: {clash} are root joints and cannot be actuated")
        if len(set(act_ids)) != len(act_ids):
            raise SpecError(f"actuated_joints: names repeat in {list(spec.actuated_joints)}")

    def dofs_of(joints):
        out = []
        for j in joints:
            width = {0: 6, 1: 3, 2: 1, 3: 1}[int(model.jnt_type[j])]
            out.extend(range(model.jnt_dofadr[j], model.jnt_dofadr[j] + width))
        return np.asarray(sorted(out), dtype=np.int32)

    actuated_dofs = dofs_of(act_ids)
    passive_dofs = dofs_of([j for j in non_root if j not in act_ids])

    contact_body, contact_pos, seen = [], [], set()
    for i, cp in enumerate(spec.contact_points):
        field = f"contact_points[{i}] ({cp.name!r})"
        if cp.name in seen:
            raise SpecError(f"{field}: duplicate contact point name; names so far: {sorted(seen)}")
        seen.add(cp.name)
        if sum(x is not None for x in (cp.site, cp.body, cp.geom)) != 1:
            raise SpecError(f"{field}: give exactly one of site=, body= or geom=")
        if cp.geom is not None:
            g = _lookup(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom, cp.geom, field, "geom")
            if len(cp.pos) != 3:
                raise SpecError(f"{field}: pos must have 3 numbers, got {cp.pos}")
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            contact_body.append(int(model.geom_bodyid[g]))
            contact_pos.append(model.geom_pos[g] + rot.reshape(3, 3) @ np.asarray(cp.pos, dtype=np.float64))
        elif cp.site is not None:
            s = _lookup(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite, cp.site, field, "site")
            contact_body.append(int(model.site_bodyid[s]))
            contact_pos.append(np.array(model.site_pos[s], dtype=np.float64))
        else:
            b = _lookup(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody, cp.body, field, "body")
            if len(cp.pos) != 3:
                raise SpecError(f"{field}: pos must have 3 numbers, got {cp.pos}")
            contact_body.append(b)
            contact_pos.append(np.asarray(cp.pos, dtype=np.float64))

    fluid = []
    for g_name in spec.fluid_geoms:
        g = _lookup(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom, g_name, "fluid_geoms", "geom")
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX:
            raise SpecError(
                f"fluid_geoms: geom {g_name!r} is not a box; fluid segments are flat plates "
                "and must be box geoms (normal along the thinnest axis); the model's box geoms are "
                f"{[model.geom(i).name for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_BOX]}"
            )
        fluid.append(g)
    if fluid and spec.medium_density == 0:
        raise SpecError("medium_density: fluid_geoms are given but the density is 0; give the "
                        "medium's density in kg/m^3 (1000 water, 1.2 air)")
    if fluid and (model.opt.density > 0 or model.opt.viscosity > 0):
        raise SpecError(
            "fluid_geoms: the MJCF also enables MuJoCo's own fluid model (option density="
            f"{model.opt.density}, viscosity={model.opt.viscosity}); set both to 0 so fluid "
            "forces are not counted twice")

    if spec.keyframe is None:
        qref = np.array(model.qpos0, dtype=np.float64)
    else:
        k = _lookup(model, mujoco.mjtObj.mjOBJ_KEY, model.nkey, spec.keyframe, "keyframe", "keyframe")
        qref = np.array(model.key_qpos[k], dtype=np.float64)

    lim_adr, lim_rng = [], []
    for j in range(njnt):
        if j in root_ids or not model.jnt_limited[j] or model.jnt_type[j] not in (2, 3):
            continue
        lim_adr.append(int(model.jnt_qposadr[j]))
        lim_rng.append(np.array(model.jnt_range[j], dtype=np.float64))

    standing_height = _root_height(model, qref, root_body)

    from cio_jax.model import rigid_body  # here: rigid_body reads the Character type

    problems = rigid_body.unsupported(model)
    if problems:
        raise SpecError("xml: the soft inverse dynamics does not support " + "; ".join(problems)
                        + "; remove them from the model")
    idle = rigid_body.idle_tendons(model)
    if idle:
        note = (f"the model's fixed tendons {idle} have no stiffness, damping, friction loss, armature, limit or "
                f"actuator: they do nothing, and the inverse dynamics leaves them out")
        notes.append(note)
        warnings.warn(f"{path.name}: {note}", ModelOptionWarning, stacklevel=2)
    # Contacts and joint limits are soft terms of our own (costs.py): MuJoCo's constraint
    # solver must not add its forces to the inverse dynamics.
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    mjx_model = mjx.put_model(model)
    name = path.stem
    ch = Character(
        spec=spec,
        name=name,
        mj_model=model,
        mjx_model=mjx_model,
        reference_qpos=qref,
        root_body=root_body,
        root_dofs=root_dofs,
        actuated_dofs=actuated_dofs,
        passive_dofs=passive_dofs,
        contact_body=np.asarray(contact_body, dtype=np.int32),
        contact_local_pos=np.asarray(contact_pos, dtype=np.float64).reshape(-1, 3),
        fluid_geom=np.asarray(fluid, dtype=np.int32),
        limited_qpos=np.asarray(lim_adr, dtype=np.int32),
        limited_range=np.asarray(lim_rng, dtype=np.float64).reshape(-1, 2),
        total_mass=float(np.sum(model.body_mass)),
        standing_height=standing_height,
        length_scale=standing_height if standing_height > 0.05 else 0.5 * float(model.stat.extent),
        notes=tuple(notes),
    )
    if spec.start_pose == "stand":
        from cio_jax.model import standing  # here: standing reads the Character type

        stance = standing.stand(ch)
        height = _root_height(model, stance.qpos, root_body)
        ch = dataclasses.replace(ch, reference_qpos=stance.qpos, standing_height=height,
                                 length_scale=height if height > 0.05 else 0.5 * float(model.stat.extent),
                                 notes=ch.notes + (stance.note,))
        if not stance.converged or stance.on_ground < stance.n_contacts:
            warnings.warn(f"{path.name}: {stance.note}", ModelOptionWarning, stacklevel=2)
    return ch


def _root_height(model: mujoco.MjModel, q: np.ndarray, root_body: int) -> float:
    """The root body's height (m) at pose q."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    return float(data.xpos[root_body][2])
