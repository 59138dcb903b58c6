"""The results report of ``hallnb reproduce``: the paper's headline numbers beside ours.

Notebooks record their headline numbers with :func:`hallnb.face.outputs.record_results`
into ``tables/results_<stage>.json``. A value is a number, a list, a nested dict, or a
*leaf* ``{"ours": ..., "paper": ..., "unit": ..., "labels": [...], "note": ...}`` (only
``ours`` is required; ``ours`` and ``paper`` may be lists of the same length, ``labels``
names their elements). Nested keys join with dots and list elements get ``[i]``:
``{"one_segment": {"strain_error_mean": {"ours": [0.9, 0.8, 0.6]}}}`` gives the keys
``one_segment.strain_error_mean[0]`` .. ``[2]`` (:func:`flatten_results`).

The paper's headline numbers (:data:`hallnb.face.headlines.HEADLINES`) are put beside
ours, each missing one with the reason; everything else that the notebooks record is
listed per stage. ``--seeds`` runs show mean, spread (sample
standard deviation) and range over the seeds (:func:`aggregate_seeds`).
"""

from __future__ import annotations

import html
import json
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hallnb.errors import InputError
from hallnb.face.headlines import DERIVED_PERCENT, HEADLINES, STAGES, Headline, figure_caption

# --------------------------------------------------------------------- reading results


@dataclass(frozen=True)
class Entry:
    """One recorded number (or text) with what the paper says, if the notebook said it."""

    ours: Any
    paper: Any = None
    unit: str | None = None
    label: str | None = None
    note: str | None = None
    source: str | None = None


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def flatten_results(results: Mapping[str, Any], prefix: str = "") -> dict[str, Entry]:
    """Flatten a results dict into ``dotted.key[i] -> Entry`` (see the module docstring)."""
    out: dict[str, Entry] = {}

    def leaf(key: str, d: Mapping[str, Any]) -> None:
        ours, paper = d.get("ours"), d.get("paper")
        unit, note, labels, src = d.get("unit"), d.get("note"), d.get("labels"), d.get("source")
        if isinstance(ours, (list, tuple)):
            for i, v in enumerate(ours):
                p = paper[i] if isinstance(paper, (list, tuple)) and i < len(paper) else paper
                lab = labels[i] if isinstance(labels, (list, tuple)) and i < len(labels) else None
                out[f"{key}[{i}]"] = Entry(v, p, unit, lab, note, src)
        else:
            out[key] = Entry(ours, paper, unit, None, note, src)

    def walk(key: str, v: Any) -> None:
        if isinstance(v, Mapping):
            if "ours" in v:
                leaf(key, v)
            else:
                for k, x in v.items():
                    walk(f"{key}.{k}" if key else str(k), x)
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                walk(f"{key}[{i}]", x)
        else:
            out[key] = Entry(v)

    walk(prefix, results)
    return out


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc


def read_results(results_root: str | Path) -> dict[str, dict[str, Any]]:
    """``stage -> results dict`` from ``<results_root>/tables/results_<stage>.json``, by stage."""
    tables = Path(results_root) / "tables"
    out = {}
    for path in sorted(tables.glob("results_*.json")):
        data = _read_json(path)
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a JSON object, got {type(data).__name__}")
        out[path.stem.removeprefix("results_")] = data
    return out


# --------------------------------------------------------------------- seeds


def aggregate_seeds(per_seed: Mapping[int, Mapping[str, Mapping[str, Any]]]) -> dict[str, Any]:
    """Mean and spread of every recorded number over seeds.

    Parameters
    ----------
    per_seed : ``seed -> stage -> results dict`` (as :func:`read_results` returns).

    Returns
    -------
    dict
        ``"<stage>:<key>" -> {"mean", "std", "min", "max", "n", "seeds", "values",
        "paper", "unit", "label"}``; ``std`` is the sample standard deviation
        (``ddof=1``), ``None`` for one seed. Only numbers are aggregated; a key that a
        seed lacks is counted over the seeds that have it (``n``).
    """
    collected: dict[str, dict[str, Any]] = {}
    for seed in sorted(per_seed):
        for stage, results in per_seed[seed].items():
            for key, e in flatten_results(results).items():
                if not _is_number(e.ours):
                    continue
                meta = {k: getattr(e, k) for k in ("paper", "unit", "label", "source")}
                slot = collected.setdefault(f"{stage}:{key}", {"seeds": [], "values": [], **meta})
                slot["seeds"].append(int(seed))
                slot["values"].append(float(e.ours))
    for slot in collected.values():
        v = np.asarray(slot["values"])
        slot.update(
            n=int(v.size),
            mean=float(v.mean()),
            std=float(v.std(ddof=1)) if v.size > 1 else None,
            min=float(v.min()),
            max=float(v.max()),
        )
    return collected


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    return format(v, ".3g") if isinstance(v, float) and math.isfinite(v) else str(v)


def _fmt_stats(s: Mapping[str, Any]) -> str:
    if s["std"] is None:
        return f"{_fmt(s['mean'])} (n=1)"
    return f"{_fmt(s['mean'])} ± {_fmt(s['std'])} (n={s['n']})"


def seeds_summary_markdown(summary: Mapping[str, Any]) -> str:
    """The seeds summary as a Markdown table."""
    rows = [
        "| stage:key | mean ± std (n) | min | max | paper | unit |",
        "|---|---|---|---|---|---|",
    ]
    for key, s in summary.items():
        name = f"{key} ({s['label']})" if s.get("label") else key
        rows.append(
            f"| {name} | {_fmt_stats(s)} | {_fmt(s['min'])} | {_fmt(s['max'])} | "
            f"{_fmt(s['paper'])} | {s['unit'] or ''} |"
        )
    if len(rows) == 2:
        rows.append("| (no numbers recorded) | | | | | |")
    return "\n".join(rows)


def write_seeds_summary(summary: Mapping[str, Any], run_dir: str | Path) -> Path:
    """Write ``seeds_summary.json`` and ``seeds_summary.md`` into ``run_dir``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "seeds_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (run_dir / "seeds_summary.md").write_text(seeds_summary_markdown(summary) + "\n")
    return run_dir / "seeds_summary.json"


# --------------------------------------------------------------------- the report


def _cell(text: Any, width: int = 120) -> str:
    """Text safe inside a Markdown table cell."""
    t = " ".join(str(text).split()).replace("|", "/")
    return t if len(t) <= width else t[: width - 3] + "..."


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path, start)).as_posix()


def _lookup(
    key: str, results: Mapping[str, Mapping[str, Entry]], summary: Mapping[str, Any]
) -> tuple[str, str, Any, str | None] | None:
    """(ours as text, stage, the notebook's paper value, its source) for a flattened key."""
    for name, s in summary.items():
        stage, _, k = name.partition(":")
        if k == key:
            return _fmt_stats(s), stage, s.get("paper"), s.get("source")
    for stage, flat in results.items():
        if key in flat:
            e = flat[key]
            return _fmt(e.ours), stage, e.paper, e.source
    return None


def _disagrees(theirs: Any, paper: Any) -> bool:
    """Whether a notebook's "paper" number differs from the paper's (beyond rounding)."""
    if not (_is_number(theirs) and _is_number(paper)):
        return False
    return not math.isclose(float(theirs), float(paper), rel_tol=1e-6)


def _missing_reason(
    stage: str, manifest: Mapping[str, Any], key: str, results: Mapping[str, Mapping[str, Entry]]
) -> str:
    for flat in results.values():  # a notebook said why (``not_recorded``)
        for k, e in flat.items():
            if k.startswith("not_recorded.") and key.startswith(k.removeprefix("not_recorded.")):
                return str(e.ours)
    stems = [nb["stem"] for nb in manifest.get("notebooks", [])]
    runs = manifest.get("runs", [])
    mine = [s for s in stems if s.startswith(stage + "_")]
    if not mine:
        return f"notebook {stage} ({STAGES.get(stage, '?')}) was not run"
    failed = [r for r in runs if r["notebook"] in mine and not r["ok"]]
    if failed:
        return f"{failed[0]['notebook']} failed"
    done = [r for r in runs if r["notebook"] in mine]
    if not done:
        return f"{mine[0]} was skipped after an earlier failure"
    return f"{mine[0]} ran but did not record it"


def _stage_source(stage: str, results: Mapping[str, Mapping[str, Entry]]) -> str:
    """What a notebook's numbers were computed on where a number does not say: its
    recorded ``source``, the magnetic model (the design stage), or the studies' own
    simulated takes."""
    flat = results.get(stage, {})
    if "source" in flat and isinstance(flat["source"].ours, str):
        return flat["source"].ours
    if stage.startswith("01"):
        return "the magnetic model (Magpylib), no takes"
    if stage.startswith("08"):
        return "takes the studies simulated themselves"
    return "(the notebook did not record it)"


def _derived(
    key: str, results: Mapping[str, Mapping[str, Entry]], summary: Mapping[str, Any]
) -> tuple[str, str, Any, str | None] | None:
    """A :data:`DERIVED_PERCENT` key computed from its two recorded numbers (one run)."""
    if key not in DERIVED_PERCENT or summary:
        return None
    num_key, den_key = DERIVED_PERCENT[key]
    for stage, flat in results.items():
        num, den = flat.get(num_key), flat.get(den_key)
        if num and den and _is_number(num.ours) and _is_number(den.ours) and den.ours:
            return _fmt(100 * float(num.ours) / float(den.ours)), stage, None, num.source
    return None


@dataclass
class Gathered:
    """What a run left: seeds summary, single-run results, problems, output folders."""

    summary: dict[str, Any]
    results: dict[str, dict[str, Entry]]
    problems: list[str]
    #: (results root, notebook numbers whose files count there or None for all)
    output_roots: list[tuple[Path, set[str] | None]]
    #: The rigs of the run's data folder (``run.json``'s ``rigs``).
    rigs: list[dict[str, Any]] = field(default_factory=list)


def _outputs(gathered: Gathered, kind: str, *patterns: str) -> list[Path]:
    """The files of ``kind`` (``figures``, ``tables``) that count in the run's output
    folders, each folder's in name order, pattern after pattern."""
    return [
        p
        for root, keep in gathered.output_roots
        for pattern in patterns
        for p in sorted((root / kind).glob(pattern))
        if keep is None or p.name[:2] in keep
    ]


def gather(manifest: Mapping[str, Any]) -> Gathered:
    """Collect a run's results as its manifest (``run.json``) describes them.

    A one-seed run reads every results file of its results root. A several-seed run
    aggregates the per-seed notebooks over the seed folders and reads the notebooks that
    ran once from the results root; files there of notebooks that did not run once (left
    from earlier runs) are ignored.
    """
    seeds = list(manifest.get("seeds", [0]))
    roots = {int(k): Path(v) for k, v in manifest.get("results_dirs", {}).items()}
    notebooks = manifest.get("notebooks", [])
    shared = {nb["stem"] for nb in notebooks if not nb.get("seeded")}
    seeded = {nb["stem"] for nb in notebooks if nb.get("seeded")}
    results_root = Path(manifest.get("results_root", next(iter(roots.values()), Path("."))))
    problems: list[str] = []

    def load(root: Path, keep: set[str] | None) -> dict[str, dict[str, Any]]:
        try:
            found = read_results(root)
        except InputError as exc:
            problems.append(str(exc))
            return {}
        return {k: v for k, v in found.items() if keep is None or k in keep}

    if len(seeds) > 1:
        summary = aggregate_seeds({s: load(r, seeded) for s, r in roots.items()})
        results = {k: flatten_results(v) for k, v in load(results_root, shared).items()}
        first = [(roots[seeds[0]], None)] if seeds[0] in roots else []
        output_roots = [(results_root, {s[:2] for s in shared}), *first]
    else:
        summary = {}
        results = {k: flatten_results(v) for k, v in load(results_root, None).items()}
        output_roots = [(results_root, None)]
    return Gathered(summary, results, problems, output_roots, list(manifest.get("rigs") or []))


def write_report(run_dir: str | Path, manifest: Mapping[str, Any]) -> Path:
    """Write ``report.md`` (and ``report.html``) into ``run_dir`` from a run's manifest.

    Missing stages, results and figures are named in the report, never fatal.

    Parameters
    ----------
    run_dir : str or Path
        The run's output folder (created if missing); the report's links are relative to it.
    manifest : Mapping
        What :func:`hallnb.face.reproduce.reproduce` writes to ``run.json``.

    Returns
    -------
    Path
        The written ``report.md``.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    gathered = gather(manifest)
    summary, results = gathered.summary, gathered.results
    md: list[str] = _report_header(manifest)
    headlines, missing, catalogued = _headlines_section(results, summary, manifest)
    md += headlines
    md += _warnings_section(results, manifest)
    md += _bullets("### Missing", missing)
    md += _others_section(summary, results, catalogued)
    md += _notebooks_section(manifest, run_dir)
    md += _figures_section(gathered, run_dir)
    tables = _outputs(gathered, "tables", "*.md")
    links = [f"- [{p.stem}]({_rel(p, run_dir)})" for p in tables] or ["(no tables were written)"]
    md += ["## Tables", "", *links, ""]
    md += _bullets("## Problems reading results", gathered.problems)
    versions = manifest.get("versions", {}).items()
    md += ["## Environment", "", "| package | version |", "|---|---|"]
    md += [*(f"| {k} | {v} |" for k, v in versions), ""]
    text = "\n".join(md)
    path = run_dir / "report.md"
    path.write_text(text)
    (run_dir / "report.html").write_text(markdown_to_html(text, title="hallnb results report"))
    return path


def _bullets(title: str, items: list[str]) -> list[str]:
    """A section listing ``items``, or nothing without them."""
    return [title, "", *(f"- {x}" for x in items), ""] if items else []


def _report_header(manifest: Mapping[str, Any]) -> list[str]:
    """The report's title and the run's facts (when, command, sizes, seeds, data, time)."""
    seeds = list(manifest.get("seeds", [0]))
    md: list[str] = ["# hallnb results report", ""]
    sizes = (
        "quick (each notebook's small sizes)"
        if manifest.get("quick")
        else "full (the paper's sizes)"
    )
    data = manifest.get("data_dir") or "the paper's two rigs, simulated into a data folder"
    kinds = [
        f"{r['name']}: {r['segments']} segment(s), "
        + ("simulated" if r["simulated"] else "recorded")
        for r in manifest.get("rigs") or []
    ]
    if kinds:
        data += f" ({'; '.join(kinds)})"
    md += [
        f"- finished: {manifest.get('finished', '?')}",
        f"- command: `{manifest.get('command') or 'hallnb reproduce'}`",
        f"- sizes: {sizes}",
        f"- seeds: {', '.join(map(str, seeds))}"
        + (" (mean ± sample standard deviation over seeds)" if len(seeds) > 1 else ""),
        f"- data: {data}",
        f"- extra parameters: {manifest.get('params') or 'none'}",
        f"- total wall time: {manifest.get('wall_s', 0):.1f} s",
        "",
    ]
    return md


def _headlines_section(
    results: Mapping[str, Mapping[str, Entry]],
    summary: Mapping[str, Any],
    manifest: Mapping[str, Any],
) -> tuple[list[str], list[str], set[str]]:
    """The table of :data:`HEADLINES` beside ours with its notes; also the missing
    headlines (one line each) and every key the table shows."""
    source = (
        f"the takes in {manifest['data_dir']}"
        if manifest.get("data_dir")
        else "the paper's two rigs, simulated"
    )
    rigs = manifest.get("rigs")
    kinds = None if rigs is None else {r["segments"] for r in rigs}
    md = ["## Headline numbers: the paper beside ours", ""]
    md += [
        "*from* names the notebook that recorded a number and *source* the takes it was "
        f"computed on, simulated or recorded (this run's data: {source}).",
        "",
    ]
    for n, what in ((1, "one-segment"), (3, "three-segment")):
        if kinds is not None and n not in kinds:
            md += [f"No {what} rig in this run's data: its rows of the paper are left out.", ""]
    md += ["| what | | paper | ours | unit | from | source |", "|---|---|---|---|---|---|---|"]
    missing: list[str] = []
    notes: list[str] = []
    catalogued: set[str] = set()
    for h in HEADLINES:
        if kinds is not None and h.segments is not None and h.segments not in kinds:
            catalogued.update(key for key, _, _ in h.expand())
            continue
        mark = ""
        if h.note:
            if h.note not in notes:
                notes.append(h.note)
            mark = f" [{notes.index(h.note) + 1}]"
        rows, absent = _headline_rows(h, mark, results, summary)
        md += rows
        catalogued.update(key for key, _, _ in h.expand())
        if absent:
            which = "all" if len(absent) == len(h.expand()) else ", ".join(absent)
            why = _missing_reason(h.stage, manifest, h.key, results)
            missing.append(f"{h.what} (`{h.key}`, {which}): {why}")
    md.append("")
    md += [f"[{i}] {n}" for i, n in enumerate(notes, 1)]
    if notes:
        md.append("")
    return md, missing, catalogued


def _headline_rows(
    h: Headline,
    mark: str,
    results: Mapping[str, Mapping[str, Entry]],
    summary: Mapping[str, Any],
) -> tuple[list[str], list[str]]:
    """The table rows of one headline and the labels (or keys) of its missing numbers."""
    rows: list[str] = []
    absent: list[str] = []
    for j, (key, label, paper) in enumerate(h.expand()):
        found = _lookup(key, results, summary) or _derived(key, results, summary)
        if found is None:
            absent.append(label or key)
        ours, src, theirs, origin = found if found is not None else ("missing", "", None, None)
        if _disagrees(theirs, paper):
            ours += f" (its paper value {_fmt(theirs)} differs)"
        what = h.what + mark if j == 0 else ""
        where = (origin or _stage_source(src, results)) if src else ""
        rows.append(f"| {what} | {label} | {_fmt(paper)} | {ours} | {h.unit} | {src} | {where} |")
    return rows, absent


def _warnings_section(
    results: Mapping[str, Mapping[str, Entry]], manifest: Mapping[str, Any]
) -> list[str]:
    """What each notebook warned about: the warnings its cells printed (``run.json``'s
    ``warnings``) and those it recorded (``...warnings[i]`` texts, e.g. a marker layout's)."""
    by_stage: dict[str, list[str]] = {}
    for r in manifest.get("runs", []):
        by_stage.setdefault(f"{r['notebook']} (seed {r['seed']})", []).extend(r.get("warnings", []))
    for stage, flat in results.items():
        for key, e in flat.items():
            if re.search(r"(^|\.)warnings\[\d+\]$", key) and isinstance(e.ours, str):
                by_stage.setdefault(stage, []).append(f"{key.split('.warnings')[0]}: {e.ours}")
    by_stage = {k: v for k, v in by_stage.items() if v}
    if not by_stage:
        return []
    md = ["## Warnings", ""]
    for stage, texts in by_stage.items():
        md += [f"### {stage}", "", *(f"- {_cell(w, 400)}" for w in texts), ""]
    return md


def _others_section(
    summary: Mapping[str, Any], results: Mapping[str, Mapping[str, Entry]], catalogued: set[str]
) -> list[str]:
    """Every recorded number that is not a headline, folded per notebook."""
    md = ["## Everything else the notebooks recorded", ""]
    md += [
        "Every other number, per notebook, folded (click to open). Keys are the notebooks' "
        "own names (`a.b[i]`: element i of the list b in a); the unit column says what each "
        "one measures.",
        "",
    ]
    found: list[tuple[str, str, Entry]] = []
    for name, s in summary.items():
        stage, _, key = name.partition(":")
        found.append((stage, key, Entry(_fmt_stats(s), s["paper"], s["unit"], s.get("label"))))
    found += [(stage, k, e) for stage, flat in results.items() for k, e in flat.items()]
    others: dict[str, list[str]] = {}
    for stage, key, e in found:
        if key not in catalogued:
            row = f"| {key} | {e.label or ''} | {_fmt(e.ours)} | {_fmt(e.paper)} |"
            others.setdefault(stage, []).append(f"{row} {e.unit or ''} |")
    if not others:
        md += ["(nothing)", ""]
    for stage in sorted(others):
        title = f"{stage} ({len(others[stage])} numbers)"
        md += [f'<details markdown="1"><summary>{html.escape(title)}</summary>', ""]
        md += ["| key | label | ours | paper | unit |", "|---|---|---|---|---|"]
        md += others[stage] + ["", "</details>", ""]
    return md


def _notebooks_section(manifest: Mapping[str, Any], run_dir: Path) -> list[str]:
    """The table of notebook runs (status, time, executed copy) and the absent stages."""
    md = ["## Notebooks", ""]
    md += ["| notebook | seed | status | wall time | executed copy | parameters |"]
    md += ["|---|---|---|---|---|---|"]
    for r in manifest.get("runs", []):
        status = "ok" if r["ok"] else "FAILED"
        if r.get("failure"):
            f = r["failure"]
            status += f" in cell {f['cell']}: {f['ename']}: {_cell(f['evalue'])}"
        params = ", ".join(f"{k}={v!r}" for k, v in r["parameters"].items() if k != "out_dir")
        link = f"[{Path(r['executed']).name}]({_rel(Path(r['executed']), run_dir)})"
        md.append(
            f"| {r['notebook']} | {r['seed']} | {status} | {r['wall_s']:.1f} s | {link} | "
            f"{params} |"
        )
    stems = [nb["stem"] for nb in manifest.get("notebooks", [])]
    absent = [
        f"{n} {w}" for n, w in STAGES.items() if not any(s.startswith(n + "_") for s in stems)
    ]
    md.append("")
    if absent:
        md += ["Stages without a notebook in this run: " + "; ".join(absent) + ".", ""]
    return md


def _figures_section(gathered: Gathered, run_dir: Path) -> list[str]:
    """Every figure of the run's output folders, by name, with its caption."""
    md = ["## Figures", ""]
    figs = sorted(_outputs(gathered, "figures", "*.png", "*.gif"), key=lambda p: p.name)
    if not figs:
        md += ["(no figures were written)", ""]
    rigs = sorted((r["name"] for r in gathered.rigs), key=len, reverse=True)
    groups: dict[str, list[Path]] = {}
    for p in figs:
        rig = next((r for r in rigs if f"_{r}_" in f"{p.stem}_"), "")
        groups.setdefault(rig, []).append(p)
    for rig in sorted(groups, key=lambda r: (r != "", r)):
        md += [f"### {'rig ' + rig if rig else 'Not of one rig'}", ""]
        for p in groups[rig]:
            caption = figure_caption(p.stem) or "(no caption)"
            md += [f"#### {p.stem}", "", f"![{p.stem}]({_rel(p, run_dir)})", "", f"*{caption}*", ""]
    return md


def rewrite_report(run_dir: str | Path) -> Path:
    """Rewrite ``report.md`` / ``.html`` of an earlier run from its ``run.json``."""
    manifest_path = Path(run_dir) / "run.json"
    if not manifest_path.is_file():
        raise InputError(f"{manifest_path}: no such file; run hallnb reproduce first")
    return write_report(run_dir, _read_json(manifest_path))


# --------------------------------------------------------------------- Markdown to HTML


def markdown_to_html(text: str, title: str = "report") -> str:
    """HTML of the report's Markdown (the ``markdown`` package, with tables and folds).

    Parameters
    ----------
    text : str
        Markdown.
    title : str
        The page's title.

    Returns
    -------
    str
        A whole HTML page.
    """
    import markdown

    body = markdown.markdown(text, extensions=["tables", "md_in_html"])
    return (
        f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{html.escape(title)}"
        "</title><style>body{font-family:sans-serif;max-width:70em;margin:auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
        f"</style></head><body>\n{body}\n</body></html>\n"
    )
