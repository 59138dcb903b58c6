"""The import graph follows the house (ARCHITECTURE in the README): data flows one way, stages
never import the face or the evaluation, matplotlib only in ``plot.py``, the simulator's truth
only in evaluation, underscore names only inside their own subpackage; and the package stays
small (modules under 800 lines, a short public API).

Every ``import`` and ``from`` of every hallnb module is read with :mod:`ast`, those inside
functions included; the test prints every violation as ``file:line: rule: target``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("kernels", "physics", "rig", "data", "learn", "shape")  # in the order data flows
BASE = ("hallnb.paper", "hallnb.errors", "hallnb._version", "hallnb.progress", "hallnb.lazy")
TRUTH_READERS = ("hallnb.evaluation", "hallnb.rig.sim")  # rig.sim writes the truth


def _within(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def imports(module: str, source: str, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, target)`` for every import in ``source``; ``from a import b`` gives ``a.b``."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            up = package[: len(package) - node.level + 1] if node.level else []
            base = ".".join([*up, node.module] if node.module else up)
            found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return found


#: The house's size limits (issue 25): lines per module, names in all ``__all__`` lists.
MAX_MODULE_LINES = 800
MAX_PUBLIC_NAMES = 250


def _subpackage(name: str) -> str:
    """``hallnb.learn.x.y`` -> ``learn``; in a top-level module (``hallnb.paper.X``) -> ``""``."""
    parts = name.split(".")
    return parts[1] if len(parts) > 2 and (ROOT / "hallnb" / parts[1]).is_dir() else ""


def _private_part(target: str) -> str | None:
    """The first ``_name`` (not a ``__dunder__``) in a dotted ``hallnb`` target, if any."""
    for part in target.split(".")[1:]:
        if part.startswith("_") and not (part.startswith("__") and part.endswith("__")):
            return part
    return None


def rules_broken(module: str, target: str) -> list[str]:
    """The rules that ``import target`` in ``module`` breaks (none: an empty list)."""
    stage = module.split(".")[1] if module.count(".") else ""
    if _within(target, "matplotlib"):
        return [] if module.endswith(".plot") else ["matplotlib outside a plot.py"]
    if not _within(target, "hallnb"):
        return []
    bad = []
    private = _private_part(target)
    if private and _subpackage(target) != _subpackage(module + ".x"):
        bad.append(f"{private} imported outside its subpackage")
    if stage == "kernels" and not _within(target, "hallnb.kernels", "hallnb.errors"):
        bad.append("kernels imports only kernels and hallnb.errors")
    if stage in STAGES and _within(target, "hallnb.face", "hallnb.evaluation"):
        bad.append("a stage imports the face or the evaluation")
    elif stage in STAGES[1:]:
        earlier = [f"hallnb.{s}" for s in STAGES[: STAGES.index(stage) + 1]]
        if not _within(target, *earlier, *BASE) and target not in ("hallnb", "hallnb.__version__"):
            bad.append("a stage imports a later stage or a non-stage")
    if stage == "evaluation" and _within(target, "hallnb.face"):
        bad.append("evaluation imports the face")
    if stage == "data" and _within(target, "hallnb.rig.sim"):
        bad.append("data imports the simulator")
    if target.endswith(".read_truth") and not _within(module, *TRUTH_READERS):
        bad.append("read_truth outside evaluation")
    return bad


def violations() -> list[str]:
    out = []
    for path in sorted((ROOT / "hallnb").rglob("*.py")):
        where, parts = path.relative_to(ROOT), path.relative_to(ROOT).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        source = path.read_text()
        for line, target in imports(module, source, parts[-1] == "__init__"):
            out += [f"{where}:{line}: {rule}: {target}" for rule in rules_broken(module, target)]
        if not _within(module, *TRUTH_READERS):
            for node in ast.walk(ast.parse(source)):
                if getattr(node, "value", None) == "truth.npz" or (
                    getattr(node, "attr", None) == "read_truth"
                ):
                    out.append(f"{where}:{node.lineno}: truth outside evaluation: truth.npz")
    return out


def test_the_rules_can_fail():
    src = "def f():\n    from .b import c\n    import matplotlib.pyplot\n"
    assert imports("hallnb.x.a", src) == [(2, "hallnb.x.b.c"), (3, "matplotlib.pyplot")]
    assert rules_broken("hallnb.data.x", "hallnb.rig.sim.read_truth")
    assert rules_broken("hallnb.physics.x", "hallnb.learn.y")
    assert rules_broken("hallnb.kernels.x", "hallnb.paper.TABLE")
    assert rules_broken("hallnb.evaluation.x", "hallnb.face.pipeline")
    assert rules_broken("hallnb.face.x", "matplotlib.pyplot")
    assert not rules_broken("hallnb.kernels.x", "hallnb.errors.InputError")
    assert not rules_broken("hallnb.shape.x", "hallnb.progress.progress")
    assert not rules_broken("hallnb.face.plot", "matplotlib.figure.Figure")
    assert rules_broken("hallnb.face.x", "hallnb.learn.strainnet._forward")
    assert rules_broken("hallnb.face.x", "hallnb.learn._mlp.forward")
    assert rules_broken("hallnb.face.cli", "hallnb._version.__version__")
    assert not rules_broken("hallnb.learn.x", "hallnb.learn._mlp.forward")
    assert not rules_broken("hallnb.rig.sim.x", "hallnb.rig.board._boardport.open_port")
    assert not rules_broken("hallnb.learn.x", "hallnb.__version__")
    assert not rules_broken("hallnb", "hallnb._version.__version__")


def test_imports_follow_the_house():
    bad = violations()
    print("\n".join(bad))
    assert not bad, f"{len(bad)} violations:\n" + "\n".join(bad)


def _all_names(tree: ast.Module) -> list[str]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            try:
                return list(ast.literal_eval(node.value))
            except ValueError:
                return ["<__all__ is not a literal list>"]
    return []


def test_the_package_stays_small():
    """No module over 800 lines; at most 250 public names in all ``__all__`` lists together,
    and those lists only in a stage's ``__init__`` (or a top-level module): the public API."""
    long, public, stray = [], 0, []
    for path in sorted((ROOT / "hallnb").rglob("*.py")):
        where = path.relative_to(ROOT)
        text = path.read_text()
        if (n := len(text.splitlines())) > MAX_MODULE_LINES:
            long.append(f"{where}: {n} lines")
        names = _all_names(ast.parse(text))
        public += len(names)
        if names and path.name != "__init__.py" and len(where.parts) > 2:
            stray.append(f"{where}: __all__ outside a stage's __init__")
    print("\n".join(long + stray), f"\n{public} public names")
    assert not long, f"modules over {MAX_MODULE_LINES} lines:\n" + "\n".join(long)
    assert not stray, "\n".join(stray)
    assert public <= MAX_PUBLIC_NAMES, (
        f"{public} names in __all__ lists (at most {MAX_PUBLIC_NAMES})"
    )
