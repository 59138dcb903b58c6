"""The import graph follows the house (ARCHITECTURE in the README): data flows one way, stages
never import the face or the evaluation, matplotlib only in ``plot.py``, the simulator's truth
only in evaluation.

Every ``import`` and ``from`` of every hallnb module is read with :mod:`ast`, those inside
functions included; the test prints every violation as ``file:line: rule: target``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("kernels", "physics", "rig", "data", "learn", "shape")  # in the order data flows
BASE = ("hallnb.paper", "hallnb.errors", "hallnb._version", "hallnb.progress")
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


def rules_broken(module: str, target: str) -> list[str]:
    """The rules that ``import target`` in ``module`` breaks (none: an empty list)."""
    stage = module.split(".")[1] if module.count(".") else ""
    if _within(target, "matplotlib"):
        return [] if module.endswith(".plot") else ["matplotlib outside a plot.py"]
    if not _within(target, "hallnb"):
        return []
    bad = []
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
    if target.endswith(".load_truth") and not _within(module, *TRUTH_READERS):
        bad.append("load_truth outside evaluation")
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
                    getattr(node, "attr", None) == "load_truth"
                ):
                    out.append(f"{where}:{node.lineno}: truth outside evaluation: truth.npz")
    return out


def test_the_rules_can_fail():
    src = "def f():\n    from .b import c\n    import matplotlib.pyplot\n"
    assert imports("hallnb.x.a", src) == [(2, "hallnb.x.b.c"), (3, "matplotlib.pyplot")]
    assert rules_broken("hallnb.data.x", "hallnb.rig.sim.load_truth")
    assert rules_broken("hallnb.physics.x", "hallnb.learn.y")
    assert rules_broken("hallnb.kernels.x", "hallnb.paper.TABLE")
    assert rules_broken("hallnb.evaluation.x", "hallnb.face.pipeline")
    assert rules_broken("hallnb.face.x", "matplotlib.pyplot")
    assert not rules_broken("hallnb.kernels.x", "hallnb.errors.InputError")
    assert not rules_broken("hallnb.shape.x", "hallnb.progress.progress")
    assert not rules_broken("hallnb.face.plot", "matplotlib.figure.Figure")


def test_imports_follow_the_house():
    bad = violations()
    print("\n".join(bad))
    assert not bad, f"{len(bad)} violations:\n" + "\n".join(bad)
