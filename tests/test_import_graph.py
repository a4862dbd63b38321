"""The package's floors: a module imports only from its own floor and the floors below
(docs/design.md §2), read from the source with `ast` (every import, also those inside
functions), so nothing is imported or compiled.

    checks, devices, exported (and __init__)       validation, the device split, AOT export: no physics
    linalg                                          block-banded Cholesky
    solver                                          window least squares, Levenberg–Marquardt
    model                                           characters, kinematics, dynamics
    cio                                             CIO: costs, problems, tasks, metrics, restarts
    joint                                           the joint method: policy, coupling, gains, outer step
    execution                                       the policy's T = 1 step, MuJoCo's hard physics
    evaluation, interactive, experimental           users of the library's stages
    config                                          settings → library objects (Hydra)
    cli                                             the console scripts
"""

import ast
import pathlib

import cio_jax

PACKAGE = pathlib.Path(cio_jax.__file__).resolve().parent
FLOORS = (
    ("", "checks", "devices", "exported"),  # "": the package's __init__ (its public names load lazily)
    ("linalg",),
    ("solver",),
    ("model",),
    ("cio",),
    ("joint",),
    ("execution",),
    ("evaluation", "interactive", "experimental"),
    ("config",),
    ("cli",),
)
FLOOR = {room: level for level, rooms in enumerate(FLOORS) for room in rooms}
# Upward imports that wait for their module's owner, each with the reason; the test fails
# when one is gone, so that it leaves this list too.
WAITING: dict = {}


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _room(module: str) -> str:
    """The subpackage (or top-level module) of `cio_jax.<room>...`; "" for the package."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _is_module(name: str) -> bool:
    path = PACKAGE.parent.joinpath(*name.split("."))
    return path.is_dir() or path.with_suffix(".py").is_file()


def _imported(module: str, path: pathlib.Path, node: ast.AST) -> list[str]:
    """The cio_jax modules that one import statement loads."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "cio_jax"]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:  # relative: from the module's own package
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        base = ".".join(package[:len(package) - node.level + 1] + ([node.module] if node.module else []))
    if base.split(".")[0] != "cio_jax":
        return []
    out = []
    for alias in node.names:
        if _is_module(f"{base}.{alias.name}"):
            out.append(f"{base}.{alias.name}")  # from cio_jax.x import submodule
        elif base == "cio_jax" and alias.name in cio_jax._PUBLIC:  # from cio_jax import <public name>
            where = cio_jax._PUBLIC[alias.name]
            out.append(where[0] if isinstance(where, tuple) else where)
        else:
            out.append(base)
    return out


def _imports():
    """(module, line, statement, imported module) of every cio_jax import in the package."""
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_name(path)
        source = path.read_text()
        for node in ast.walk(ast.parse(source, str(path))):
            for target in dict.fromkeys(_imported(module, path, node)):
                yield module, node.lineno, ast.get_source_segment(source, node), target


def test_every_room_has_a_floor():
    rooms = {p.name for p in PACKAGE.iterdir() if p.is_dir() and any(p.rglob("*.py"))}
    rooms |= {p.stem for p in PACKAGE.glob("*.py") if p.name != "__init__.py"}
    assert rooms - set(FLOOR) == set(), "place the new subpackage or module in FLOORS"


def test_no_module_imports_from_a_higher_floor():
    upward, waiting = [], set()
    for module, line, statement, target in _imports():
        here, there = _room(module), _room(target)
        if FLOOR[there] <= FLOOR[here]:
            continue
        if (module, target) in WAITING:
            waiting.add((module, target))
            continue
        upward.append(f"{module} (line {line}, floor {FLOOR[here]} {here or 'cio_jax'}) imports {target} "
                      f"(floor {FLOOR[there]} {there}): {statement}")
    assert not upward, "imports from a higher floor:\n" + "\n".join(upward)
    assert waiting == set(WAITING), f"no longer imported, remove from WAITING: {sorted(set(WAITING) - waiting)}"


def test_the_checker_sees_an_upward_import(tmp_path):
    # the resolution of `from cio_jax import X`: a submodule, a public name, or the package
    node = ast.parse("from cio_jax import solver, CostWeights\nfrom cio_jax.config.build import ConfigError").body
    path = PACKAGE / "cio" / "problem.py"
    assert _imported("cio_jax.cio.problem", path, node[0]) == ["cio_jax.solver", "cio_jax.cio.costs"]
    assert _imported("cio_jax.cio.problem", path, node[1]) == ["cio_jax.config.build"]
    assert FLOOR[_room("cio_jax.config.build")] > FLOOR[_room("cio_jax.cio.problem")]
