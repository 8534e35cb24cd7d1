"""The completion sweep's findings, table, JSON and plot (``envs.completion_sweep``; docs/completion_sweep.md).

:func:`findings` reads the targets off the measured points: along each error kind's ladder
(starting at the oracle), the glass RMSE and the cloud's phantom fraction at which the success
rate falls below the paper's 80.4 % (linear interpolation between the two points around the
crossing) and the last point at which completion is still 100 %. :func:`write_sweep_outputs`
writes ``completion_sweep_table.md``, ``completion_sweep.json`` and ``.png``; the plot is drawn with OpenCV (already a
dependency), success and completion against glass RMSE and against the phantom fraction, with
Wilson 95 % whiskers (``grasping.trials.wilson_interval``, via the totals).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from grasping.trials import PAPER_SUCCESS_FOOTNOTE, paper_success_cell, phantom_cell
from transcg.io import atomic_write_json, atomic_write_png, atomic_write_text

#: The paper's success rate on the real robot (TransCG Table V, DFNet: 37 / 46).
PAPER_SUCCESS = 37 / 46
#: The axes of the plot and the findings: the totals' keys.
AXES = (("glass_rmse_m", "glass RMSE (m)"), ("phantom_fraction", "cloud share > 3 cm in front"))
GLASS_KINDS = ("bias", "noise")


def curve(results, kind: str) -> list:
    """The oracle, then ``kind``'s points by level (those that ran)."""
    ran = [r for r in results if not r.skipped]
    return [r for r in ran if r.point.kind == "oracle"] + sorted(
        (r for r in ran if r.point.kind == kind), key=lambda r: r.point.level)


def crossing(points, axis: str, target: float = PAPER_SUCCESS) -> dict:
    """Where the success rate along ``points`` first falls below ``target``, on ``axis``.

    Returns:
        ``{"status": "crosses" | "never" | "at_start", axis: value or None, "level": value or None}``:
        interpolated between the last point at or above the target and the first below it.
    """
    ys = [r.totals["success_rate"] for r in points]
    xs = [r.totals.get(axis) or 0.0 for r in points]
    levels = [r.point.level for r in points]
    below = next((i for i, y in enumerate(ys) if y is not None and y < target), None)
    if below is None:
        return {"status": "never", axis: None, "level": None}
    if below == 0:
        return {"status": "at_start", axis: xs[0], "level": levels[0]}
    t = (ys[below - 1] - target) / (ys[below - 1] - ys[below])
    return {"status": "crosses", axis: xs[below - 1] + t * (xs[below] - xs[below - 1]),
            "level": levels[below - 1] + t * (levels[below] - levels[below - 1])}


def last_complete(points, axis: str) -> dict:
    """The last point of ``points`` (in order) before completion first drops below 100 %, and the next."""
    last = nxt = None
    for r in points:
        if r.totals["completion_rate"] < 1.0:
            nxt = r
            break
        last = r
    return {axis: None if last is None else last.totals.get(axis), "level": None if last is None else last.point.level,
            "next_" + axis: None if nxt is None else nxt.totals.get(axis),
            "next_completion": None if nxt is None else nxt.totals["completion_rate"]}


def findings(results) -> dict:
    """The targets (module docstring) per kind, and which glass error hurts most."""
    out = {"success_80": {}, "completion_100": {}}
    for kind, axis in (("bias", "glass_rmse_m"), ("noise", "glass_rmse_m"), ("phantom", "phantom_fraction")):
        pts = curve(results, kind)
        if len(pts) < 2:
            continue
        out["success_80"][kind] = {**crossing(pts, axis), **{k: v for k, v in crossing(pts, _other(axis)).items()
                                                             if k == _other(axis)}}
        out["completion_100"][kind] = last_complete(pts, axis)
    rmse = {k: v["glass_rmse_m"] for k, v in out["success_80"].items() if k in GLASS_KINDS and v["status"] != "never"}
    measured = [k for k in GLASS_KINDS if k in out["success_80"]]
    # a comparison needs both glass kinds measured; one that never crosses hurts less than one that does
    out["hurts_most"] = (min(rmse, key=rmse.get) if rmse else None) if len(measured) == len(GLASS_KINDS) else None
    return out


def _other(axis: str) -> str:
    return "phantom_fraction" if axis == "glass_rmse_m" else "glass_rmse_m"


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _ci(interval) -> str:
    return "" if interval is None else f" [{100 * interval[0]:.0f}, {100 * interval[1]:.0f}]"


def _num(x, unit="", scale=1.0, fmt=".3f") -> str:
    return "–" if x is None else f"{scale * x:{fmt}}{unit}"


def markdown_table(results) -> str:
    """One line per point: level, attempts, success and completion with intervals, the paper's
    ratio where defined, the measured glass RMSE and phantom share, wall time."""
    head = ("| point | kind | level | camera | experiments | objects | attempts | success [95 % CI] "
            "| completion [95 % CI] | paper success¹ | glass RMSE (m) | phantoms² | wall |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in results:
        p = r.point
        if r.skipped:
            lines.append(f"| {p.spec} | {p.kind} | – | {r.camera} | – | – | – | skipped: {r.skipped.split('. ')[0]} "
                         f"| | | | | |")
            continue
        c = r.totals
        spec = p.spec if r.complete else f"{p.spec} (partial³)"
        lines.append(f"| {spec} | {p.kind} | {_level(p)} | {r.camera} | {len(r.experiments)} | {c['num_objects']} "
                     f"| {c['num_attempts']} | {_pct(c['success_rate'])}{_ci(c['success_ci95'])} "
                     f"| {_pct(c['completion_rate'])}{_ci(c['completion_ci95'])} | {paper_success_cell(c, _pct, '–¹')} "
                     f"| {_num(c.get('glass_rmse_m'))} | {phantom_cell(c, _pct)} | {r.wall_s / 60:.1f} min |")
    lines += ["", f"¹ {PAPER_SUCCESS_FOOTNOTE[0].upper()}{PAPER_SUCCESS_FOOTNOTE[1:]}.  ",
              "² Share of the planner's cloud more than 3 cm in front of the true surface, mean over the attempts; in "
              "brackets the part of it off the transparent mask (invented where the sensor saw the true surface)."]
    if not all(r.complete for r in results):
        lines[-1] += "  \n³ The sweep was stopped before this point reached its attempts: its figures are those so far."
    return "\n".join(lines)


def _level(p) -> str:
    if p.kind in ("bias", "noise"):
        return f"{100 * p.level:g} cm"
    if p.kind == "phantom":
        return f"{100 * p.level:g} %"
    return "–"


def findings_text(f: dict) -> str:
    """The findings as markdown bullets."""
    lines = []
    for kind, v in f["success_80"].items():
        axis = "phantom_fraction" if kind == "phantom" else "glass_rmse_m"
        where = {"never": "stays at or above 80.4 % over the whole ladder",
                 "at_start": "is below 80.4 % already at the oracle"}.get(v["status"])
        if where is None:
            where = (f"falls to 80.4 % at {_axis_value(axis, v[axis])} (level {_level_of(kind, v['level'])}; "
                     f"{_axis_value(_other(axis), v.get(_other(axis)))})")
        c = f["completion_100"][kind]
        comp = (f"completion stays 100 % up to {_axis_value(axis, c[axis])} (level {_level_of(kind, c['level'])})"
                if c[axis] is not None or c["level"] is not None else "completion is below 100 % at the oracle")
        if c["next_completion"] is not None:
            comp += f", then {_pct(c['next_completion'])} at {_axis_value(axis, c['next_' + axis])}"
        lines.append(f"- **{kind}**: success {where}; {comp}.")
    if f.get("hurts_most"):
        lines.append(f"- Of the glass errors, **{f['hurts_most']}** brings success below 80.4 % at the lower glass RMSE.")
    return "\n".join(lines)


def _axis_value(axis: str, value) -> str:
    if value is None:
        return "–"
    return f"glass RMSE {value:.3f} m" if axis == "glass_rmse_m" else f"a phantom share of {100 * value:.1f} %"


def _level_of(kind: str, level) -> str:
    if level is None:
        return "–"
    return f"{100 * level:.1f} %" if kind == "phantom" else f"{100 * level:.1f} cm"


def results_json(results, config: dict) -> dict:
    """JSON-ready: the config, every point's totals and experiments, the findings."""
    points = [{"point": dataclasses.asdict(r.point), "camera": r.camera, "skipped": r.skipped, "wall_s": r.wall_s,
               "complete": r.complete,
               "totals": r.totals, "experiments": [e.to_dict() for e in r.experiments]} for r in results]
    return {"config": config, "points": points, "findings": findings(results)}


COLOURS = {"oracle": (0, 0, 0), "bias": (180, 119, 31), "noise": (44, 160, 44), "phantom": (40, 39, 214),
           "reference": (128, 128, 128)}  # BGR


def plot_png(results, path) -> Path:
    """Two panels (glass RMSE, phantom share): success (filled) and completion (hollow) per point
    with Wilson 95 % whiskers, one colour per kind, references labelled; a line at 80.4 %."""
    import cv2

    panels = [_panel(results, axis, label) for axis, label in AXES]
    img = np.concatenate(panels, axis=1)
    legend = np.full((40, img.shape[1], 3), 255, np.uint8)
    x = 20
    for name, colour in COLOURS.items():
        cv2.circle(legend, (x, 20), 6, colour, -1)
        cv2.putText(legend, name, (x + 10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
        x += 110
    cv2.putText(legend, "filled: success, hollow: completion, dashed: 80.4 %", (x, 25), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 0, 0), 1)
    img = np.concatenate([img, legend], axis=0)
    return atomic_write_png(path, img[..., ::-1])  # drawn in OpenCV's BGR; the writer takes RGB


def _panel(results, axis: str, label: str, w: int = 600, h: int = 420) -> np.ndarray:
    import cv2

    left, right, top, bottom = 60, 20, 30, 50
    ran = [r for r in results if not r.skipped]
    x_max = max([r.totals.get(axis) or 0.0 for r in ran] + [1e-3]) * 1.08
    x_max = min(x_max, 1.0) if axis == "phantom_fraction" else x_max  # a share: at most all of the cloud
    img = np.full((h, w, 3), 255, np.uint8)
    px = lambda v: int(round(left + (v or 0.0) / x_max * (w - left - right)))  # noqa: E731
    py = lambda v: int(round(h - bottom - v * (h - bottom - top)))  # noqa: E731
    for v in np.linspace(0, 1, 6):
        cv2.line(img, (left, py(v)), (w - right, py(v)), (225, 225, 225), 1)
        cv2.putText(img, f"{int(100 * v)}%", (8, py(v) + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for v in np.linspace(0, x_max, 5):
        text = f"{v:.3f}" if axis == "glass_rmse_m" else f"{100 * v:.0f}%"
        cv2.putText(img, text, (px(v) - 18, h - bottom + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for x in range(left, w - right, 12):
        cv2.line(img, (x, py(PAPER_SUCCESS)), (x + 6, py(PAPER_SUCCESS)), (0, 0, 0), 1)
    for kind in ("bias", "noise", "phantom"):
        pts = curve(results, kind)
        for a, b in zip(pts, pts[1:]):
            cv2.line(img, (px(a.totals.get(axis)), py(a.totals["success_rate"])),
                     (px(b.totals.get(axis)), py(b.totals["success_rate"])), COLOURS[kind], 1, cv2.LINE_AA)
    for r in ran:
        _marker(img, r, px(r.totals.get(axis)), py, COLOURS[r.point.kind])
    cv2.putText(img, label, (left, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    return img


def _marker(img, r, x: int, py, colour) -> None:
    import cv2

    c = r.totals
    for key, filled, dx in (("success", True, -3), ("completion", False, 3)):
        rate, ci = c[f"{key}_rate"], c[f"{key}_ci95"]
        if ci is not None:
            cv2.line(img, (x + dx, py(ci[0])), (x + dx, py(ci[1])), colour, 1)
        cv2.circle(img, (x + dx, py(rate)), 5, colour, -1 if filled else 1, cv2.LINE_AA)
    if r.point.kind == "reference":
        cv2.putText(img, plot_label(r.point.spec), (x + 8, py(c["success_rate"]) - 8), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, colour, 1)


def plot_label(spec: str) -> str:
    """A reference's label on the plot: its spec, or for a plug-in ``FACTORY(file stem)`` of the
    first argument that names a file (``transcg.infer:DepthCompleter,weights=runs/x.safetensors`` ->
    ``DepthCompleter(x)``): the whole spec runs across the other points."""
    from transcg.plugins import is_plugin_spec, parse_plugin_spec

    if not is_plugin_spec(spec):
        return spec
    _, factory, kwargs = parse_plugin_spec(spec)
    files = [Path(v).stem for v in kwargs.values() if isinstance(v, str) and Path(v).suffix]
    return f"{factory}({files[0]})" if files else factory


def write_sweep_outputs(results, out_dir, config: dict, command: str, wall_s: float) -> dict[str, Path]:
    """``completion_sweep_table.md`` (findings, table, command, wall time), ``completion_sweep.json``
    and ``completion_sweep.png`` in ``out_dir`` (docs/completion_sweep.md is their reading)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"md": out / "completion_sweep_table.md", "json": out / "completion_sweep.json",
             "png": out / "completion_sweep.png"}
    f = findings(results)
    atomic_write_text(paths["md"], f"# Completion sweep: results\n\nMade by `{command}` in {wall_s / 60:.1f} min "
                                   f"(the reading: [completion_sweep.md](completion_sweep.md)).\n\n"
                                   f"{findings_text(f)}\n\n{markdown_table(results)}\n\n"
                                   f"![success and completion](completion_sweep.png)\n")
    atomic_write_json(paths["json"], {**results_json(results, config), "wall_time_s": round(wall_s, 1)})
    plot_png(results, paths["png"])
    return paths
