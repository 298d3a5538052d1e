"""`crane compare`: the paper's Table 1 and figures from several runs' evaluations.

Statistics, honestly: success rate over all trials with a 95% Wilson interval (it stays inside
[0, 1] and keeps its coverage near 0 and 1, where the normal interval fails); every other metric
only over the trials that every compared method solved (the paper's fairness rule: a method that
gives up on hard lifts must not look efficient for it); and an exact McNemar test of each method's
success against the first method's, on the paired trials (same situations, same seeds). Runs
evaluated on different world sets or protocols are refused: their trials are not paired.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from ..artifacts import atomic_dir
from ..errors import CraneError
from .runner import PATHS_FILE, SUMMARY_FILE, TRIALS_FILE

KEY = ["world_id", "task_id", "repeat"]
# (column of trials.parquet, table heading) of the metrics averaged over commonly solved trials.
PAIRED_METRICS = [
    ("path_length", "path (m)"),
    ("switches", "switches"),  # the paper's operation complexity
    ("steps", "steps"),  # the paper's transportation time
    ("energy", "energy"),
    ("decision_ms_mean", "decision (ms)"),
    ("planning_ms", "compute/trial (ms)"),  # optional: all planner time of a trial
]
OPTIONAL_METRICS = ("planning_ms",)
HEADINGS = ["run", "method", "success [95% CI]", "solved", "McNemar p", "b / c"] + \
    [name for _, name in PAIRED_METRICS]
# summary.json protocol keys that must agree for trials to be paired.
PROTOCOL_KEYS = ("seed", "trials", "repeats", "order", "lidar_noise", "max_steps",
                 "safety_distance", "goal_tolerance")
Z95 = 1.959963984540054


# --------------------------------------------------------------------------- statistics


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact ends: no rounding residue
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pair counts b and c.

    Under the null the b + c discordant pairs split as Binomial(b + c, 1/2); the p-value is twice
    the smaller tail, capped at 1 (1 when there are no discordant pairs).
    """
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


# --------------------------------------------------------------------------- inputs


@dataclass
class RunEval:
    """One run's evaluation as compare reads it."""

    run_dir: Path
    label: str  # the run folder's name: unique per row even when two runs share an algorithm
    summary: dict[str, Any]
    trials: pd.DataFrame
    eval_dir: Path | None = None  # where summary and trials came from; default run_dir/eval

    @property
    def method(self) -> str:
        return str((self.summary.get("policy") or {}).get("name", self.label))

    @property
    def protocol(self) -> dict[str, Any]:
        return self.summary.get("protocol") or {}

    def paths(self) -> pd.DataFrame | None:
        p = (self.eval_dir or self.run_dir / "eval") / PATHS_FILE
        return pd.read_parquet(p) if p.is_file() else None


def load_run_eval(run_dir: str | Path) -> RunEval:
    """Read runs/NAME/eval/summary.json and trials.parquet, or say which stage to run.

    An evaluation folder itself (runs/NAME/eval-shield from `crane eval --shield`) is read too; its
    row is labelled NAME/eval-shield.
    """
    run_dir = Path(run_dir)
    ev = run_dir / "eval"
    label = run_dir.name or str(run_dir)
    if (run_dir / SUMMARY_FILE).is_file() and not ev.is_dir():
        ev, run_dir = run_dir, run_dir.parent
        label = f"{run_dir.name}/{ev.name}"
    if not (ev / SUMMARY_FILE).is_file() or not (ev / TRIALS_FILE).is_file():
        raise CraneError(f"no evaluation at {ev}: run `crane eval --policy {run_dir}` first")
    try:
        summary = json.loads((ev / SUMMARY_FILE).read_text())
        trials = pd.read_parquet(ev / TRIALS_FILE)
    except Exception as e:  # json and pyarrow raise several types for damaged files
        raise CraneError(f"the evaluation at {ev} is unreadable ({e}): run `crane eval` for "
                         f"{run_dir} again") from None
    missing = [c for c in KEY + ["success"] + [m for m, _ in PAIRED_METRICS]
               if c not in trials and c not in OPTIONAL_METRICS]
    if missing:
        raise CraneError(f"{ev / TRIALS_FILE} lacks columns {', '.join(missing)}: run `crane eval` "
                         f"for {run_dir} again")
    return RunEval(run_dir, label, summary, trials, eval_dir=ev)


def check_comparable(runs: Sequence[RunEval]) -> None:
    """Refuse, in one sentence, runs whose trials are not the same situations."""
    if not runs:
        raise CraneError("give at least one evaluated run: `crane compare runs/A runs/B`")
    labels = [r.label for r in runs]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise CraneError(f"runs named {', '.join(dup)} appear twice: compare each run once")
    first = runs[0]
    d0 = (first.protocol.get("worlds") or {}).get("digest")
    for r in runs[1:]:
        d = (r.protocol.get("worlds") or {}).get("digest")
        if d != d0:
            raise CraneError(
                f"{r.run_dir} and {first.run_dir} were evaluated on different world sets "
                f"(digest {d} vs {d0}): evaluate both on the same --worlds before comparing them")
        for key in PROTOCOL_KEYS:
            if r.protocol.get(key) != first.protocol.get(key):
                raise CraneError(
                    f"{r.run_dir} and {first.run_dir} were evaluated with different protocols "
                    f"({key} {r.protocol.get(key)} vs {first.protocol.get(key)}): rerun `crane eval` "
                    "with the same --trials, --seed and --lidar-noise for both")
        if not _same_keys(first.trials, r.trials):
            raise CraneError(f"{r.run_dir} and {first.run_dir} hold different trials although their "
                             "protocols agree: rerun `crane eval` for both")


def _same_keys(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    ka = a[KEY].sort_values(KEY).to_numpy()
    kb = b[KEY].sort_values(KEY).to_numpy()
    return ka.shape == kb.shape and bool((ka == kb).all())


# --------------------------------------------------------------------------- the table


def paired(runs: Sequence[RunEval]) -> pd.DataFrame:
    """One row per trial key, a `success` column per run label (aligned on world, task, repeat)."""
    out = None
    for r in runs:
        col = r.trials[KEY + ["success"]].rename(columns={"success": r.label})
        out = col if out is None else out.merge(col, on=KEY, how="inner")
    return out.sort_values(KEY).reset_index(drop=True)


def common_solved(runs: Sequence[RunEval]) -> pd.DataFrame:
    """The trial keys every run solved (the fairness rule's subset)."""
    p = paired(runs)
    mask = p[[r.label for r in runs]].all(axis=1)
    return p.loc[mask, KEY].reset_index(drop=True)


def comparison_table(runs: Sequence[RunEval]) -> tuple[pd.DataFrame, int]:
    """Table 1: one row per run; and the number of commonly solved trials the means are over."""
    check_comparable(runs)
    pairs = paired(runs)
    common = common_solved(runs)
    base = pairs[runs[0].label].to_numpy(bool)
    rows = []
    for r in runs:
        ok = pairs[r.label].to_numpy(bool)
        n, k = len(ok), int(ok.sum())
        lo, hi = wilson_interval(k, n)
        row: dict[str, Any] = {"run": r.label, "method": r.method, "trials": n, "successes": k,
                               "success_rate": k / n if n else float("nan"),
                               "ci95_low": lo, "ci95_high": hi}
        if r is runs[0]:
            row.update({"mcnemar_b": None, "mcnemar_c": None, "mcnemar_p": None})
        else:
            b, c = int((base & ~ok).sum()), int((~base & ok).sum())
            row.update({"mcnemar_b": b, "mcnemar_c": c, "mcnemar_p": mcnemar_exact(b, c)})
        solved = r.trials.merge(common, on=KEY, how="inner")
        for col, _ in PAIRED_METRICS:
            row[col] = float(solved[col].mean()) if len(solved) and col in solved else float("nan")
        rows.append(row)
    table = pd.DataFrame(rows)
    for col in ("mcnemar_b", "mcnemar_c"):
        table[col] = table[col].astype("Int64")  # counts, blank for the reference row
    return table, len(common)


def markdown_table(table: pd.DataFrame, n_common: int) -> str:
    """The table as GitHub markdown, with what its columns mean under it."""
    lines = ["| " + " | ".join(HEADINGS) + " |", "|" + "---|" * len(HEADINGS)]
    for row in format_rows(table):
        lines.append("| " + " | ".join(row) + " |")
    first = table["run"].iloc[0]
    lines += ["", f"Success rate over all {int(table['trials'].iloc[0])} trials with its 95% Wilson "
                  f"interval. Path length, switches (operation complexity), steps (transportation "
                  f"time), energy and decision time are means over the {n_common} trials that every "
                  f"method solved (the paper's fairness rule). McNemar: exact two-sided test of "
                  f"success against {first} on the paired trials; b = trials only {first} solved, "
                  f"c = trials only the row's method solved."]
    return "\n".join(lines) + "\n"


def format_rows(table: pd.DataFrame) -> list[list[str]]:
    """Rows of display strings under HEADINGS (shared by the rich table and the markdown)."""
    out = []
    for _, r in table.iterrows():
        p = r["mcnemar_p"]
        first = p is None or pd.isna(p)
        cells = [str(r["run"]), str(r["method"]),
                 f"{r['success_rate']:.1%} [{r['ci95_low']:.1%}, {r['ci95_high']:.1%}]",
                 f"{int(r['successes'])}/{int(r['trials'])}",
                 "-" if first else f"{p:.3g}",
                 "-" if first else f"{int(r['mcnemar_b'])} / {int(r['mcnemar_c'])}"]
        cells += [_num(r[col]) for col, _ in PAIRED_METRICS]
        out.append(cells)
    return out


def _num(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3g}" if abs(v) < 1 else f"{v:.2f}"


# --------------------------------------------------------------------------- the report


@dataclass
class Report:
    table: pd.DataFrame
    n_common: int
    out_dir: Path
    figures: list[str]
    skipped: list[str]  # figures not drawn, with why


def write_report(runs: Sequence[RunEval], out_dir: str | Path,
                 worlds: str | Path | None = None) -> Report:
    """table.md, table.csv and figures/*.png into out_dir, all or nothing.

    `worlds` overrides the world set the path figure draws obstacles from (by default the one
    recorded in the runs' summary.json, if it is still there with the same digest).
    """
    out_dir = Path(out_dir)
    table, n_common = comparison_table(runs)
    drawn, skipped = [], []
    with atomic_dir(out_dir) as tmp:
        (tmp / "table.md").write_text(markdown_table(table, n_common))
        table.assign(common_solved_trials=n_common).to_csv(tmp / "table.csv", index=False)
        fig_dir = tmp / "figures"
        fig_dir.mkdir()
        for name, draw in (("learning_curves.png", learning_curves),
                           ("path_length_per_task.png", path_length_per_task),
                           ("lifting_paths.png", lifting_paths)):
            why = draw(runs, fig_dir / name, worlds) if draw is lifting_paths else draw(runs, fig_dir / name)
            (skipped.append(f"{name}: {why}") if why else drawn.append(f"figures/{name}"))
    return Report(table, n_common, out_dir, drawn, skipped)


# --------------------------------------------------------------------------- figures
# Each figure function returns None when it drew the figure, or a short reason it did not.
# Figures are drawn on matplotlib Figure objects (no pyplot state, no display: Agg only).

METRICS_FILE = "metrics.parquet"
EVALS_FILE = "evals.parquet"
SIDE_VIEW_REACH = 3.0  # metres: the side view shows obstacles whose footprint is this close to a path
_SPLIT_COLUMNS = ("kind", "split", "phase", "mode", "stage")
_EVAL_FLAGS = ("eval", "is_eval")


def _figure(rows: int, cols: int, size: tuple[float, float]):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, constrained_layout=True)
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
    return fig, axes


def _metric_groups(df: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Training and evaluation rows of a metrics table, however the trainer marks them."""
    for col in _SPLIT_COLUMNS:
        if col in df and (pd.api.types.is_string_dtype(df[col]) or df[col].dtype == object):
            return {str(k): g for k, g in df.groupby(col)}
    for col in _EVAL_FLAGS:
        if col in df:
            flag = df[col].astype(bool)
            return {k: g for k, g in (("train", df[~flag]), ("eval", df[flag])) if len(g)}
    return {"train": df}


def _her_label(run_dir: Path) -> str:
    """The run's HER strategy from its config.json, if it records one (Fig. 5 is by strategy)."""
    try:
        conf = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        return ""
    if isinstance(conf, dict) and isinstance(conf.get("config"), dict):  # crane train's config.json
        conf = conf["config"]
    her = conf.get("her") if isinstance(conf, dict) else None
    if isinstance(her, dict):
        her = her.get("strategy")
    return f" (HER {her})" if isinstance(her, str) else ""


def learning_curves(runs: Sequence[RunEval], path: Path) -> str | None:
    """Fig. 5: success per epoch of each run's training (and its eval rows, dashed)."""
    curves = []
    for r in runs:
        mpath = r.run_dir / METRICS_FILE
        if not mpath.is_file():
            continue
        try:
            df = pd.read_parquet(mpath)
        except Exception:  # an unreadable metrics file only costs its curve
            continue
        if not {"epoch", "success"} <= set(df.columns):
            continue
        for split, g in _metric_groups(df).items():
            per_epoch = g.groupby("epoch")["success"].mean()
            if len(per_epoch):
                curves.append((f"{r.label}{_her_label(r.run_dir)}", split, per_epoch, len(curves)))
        epath = r.run_dir / EVALS_FILE  # crane train's per-epoch held-out evaluation
        if epath.is_file():
            try:
                ev = pd.read_parquet(epath)
            except Exception:
                ev = None
            if ev is not None and {"epoch", "eval_success"} <= set(ev.columns):
                curves.append((f"{r.label}{_her_label(r.run_dir)}", "held-out",
                               ev.set_index("epoch")["eval_success"], len(curves)))
    if not curves:
        return f"no run has a readable {METRICS_FILE} with epoch and success columns"
    fig, axes = _figure(1, 1, (7, 4.5))
    ax = axes[0, 0]
    colour = {}
    for label, split, s, _ in curves:
        colour.setdefault(label, f"C{len(colour)}")
        ax.plot(s.index, s.to_numpy(dtype=float), "--" if split != "train" else "-",
                color=colour[label], label=label if split == "train" else f"{label} ({split})")
    ax.set(xlabel="epoch", ylabel="success rate", ylim=(-0.02, 1.02),
           title="Learning curves: success per epoch (paper Fig. 5)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return None


def path_length_per_task(runs: Sequence[RunEval], path: Path) -> str | None:
    """Fig. 6: mean path length of solved trials per task, grouped by environment; bars min-max."""
    frames = [r.trials.assign(run=r.label) for r in runs]
    df = pd.concat(frames, ignore_index=True)
    ok = df[df["success"]]
    if ok.empty:
        return "no method solved any trial"
    worlds = sorted(df["world_id"].unique())
    cols = min(3, len(worlds))
    rows = -(-len(worlds) // cols)
    fig, axes = _figure(rows, cols, (5.0 * cols, 3.6 * rows))
    width = 0.8 / len(runs)
    for i, wid in enumerate(worlds):
        ax = axes[i // cols, i % cols]
        tasks = sorted(df.loc[df["world_id"] == wid, "task_id"].unique())
        x = np.arange(len(tasks))
        for j, r in enumerate(runs):
            g = ok[(ok["world_id"] == wid) & (ok["run"] == r.label)].groupby("task_id")["path_length"]
            stats = g.agg(["mean", "min", "max"]).reindex(tasks)
            mean = stats["mean"].to_numpy(dtype=float)
            err = np.vstack([mean - stats["min"].to_numpy(dtype=float),
                             stats["max"].to_numpy(dtype=float) - mean])
            err = np.maximum(np.nan_to_num(err), 0.0)  # a mean of equal values may round past them
            xs = x + (j - (len(runs) - 1) / 2) * width
            bars = ax.bar(xs, np.nan_to_num(mean), width, yerr=err, capsize=2, label=r.label)
            unsolved = np.isnan(mean)
            ax.plot(xs[unsolved], np.zeros(unsolved.sum()), "x", color=bars.patches[0].get_facecolor(),
                    ms=7, mew=2)
        ax.set_xticks(x, [f"T{t + 1}" for t in tasks], fontsize=8)
        ax.set(title=f"ENV{i + 1} (world {wid})", ylabel="path length (m)")
        ax.grid(axis="y", alpha=0.3)
    for k in range(len(worlds), rows * cols):
        axes[k // cols, k % cols].set_visible(False)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Path length per task and environment over solved trials; whiskers span min-max, "
                 "x = never solved (paper Fig. 6)")
    fig.savefig(path, dpi=110)
    return None


def _load_worlds(runs: Sequence[RunEval], override: str | Path | None):
    """The world set the runs were evaluated on, or None (with a reason) if it is gone or changed."""
    from ..world.storage import load_set

    wanted = (runs[0].protocol.get("worlds") or {})
    where = Path(override) if override else Path(str(wanted.get("path", "")))
    try:
        ws = load_set(where)
    except CraneError as e:
        return None, str(e)
    if wanted.get("digest") and ws.digest != wanted.get("digest"):
        return None, f"the world set at {where} is not the one the runs were evaluated on"
    return ws, ""


def _pick_lifts(runs: Sequence[RunEval], n: int) -> list[tuple[int, int, int]]:
    """Up to n (world, task, repeat) of the first repeat, those every method solved first."""
    p = paired(runs)
    p = p[p["repeat"] == p["repeat"].min()]
    solved = p[[r.label for r in runs]].all(axis=1)
    order = pd.concat([p[solved], p[~solved]]).drop_duplicates(subset=["world_id", "task_id"])
    # Spread the picks over worlds: the first lift of each world, then the second, ...
    order = order.assign(rank=order.groupby("world_id").cumcount()).sort_values(["rank", "world_id"])
    return [tuple(int(v) for v in row) for row in order[KEY].head(n).to_numpy()]


def _turn(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """z of the cross product (a - o) x (b - o): > 0 for a left turn."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (Andrew's monotone chain) of a few 2-D points, counter-clockwise."""
    pts = np.unique(points, axis=0)
    if len(pts) < 3:
        return pts

    def half(seq):
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and _turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def _footprints(world) -> list[tuple[np.ndarray, float, bool]]:
    """(xy polygon, top height, dynamic) of each obstacle; a dynamic one's is its whole corridor."""
    out = []
    for i in range(world.n_obstacles):
        c, h = world.centres[i], world.half_extents[i]
        corners = np.array([[sx * h[0], sy * h[1]] for sx in (-1, 1) for sy in (-1, 1)]) + c[:2]
        dyn = bool(world.dynamic[i]) and world.lengths[i] > 0
        if dyn:
            off = world.directions[i] * world.lengths[i] / 2
            corners = np.concatenate([corners - off, corners + off])
        out.append((_hull(corners), float(c[2] + h[2]), dyn))
    return out


def _polygon_distance(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(n,) distance of points to a convex counter-clockwise polygon (0 inside), vectorised."""
    a = poly
    ab = np.roll(poly, -1, axis=0) - a
    ap = pts[:, None, :] - a[None]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    edge = np.linalg.norm(ap - t[..., None] * ab, axis=-1).min(axis=1)
    inside = ((ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]) >= 0).all(axis=1)
    return np.where(inside, 0.0, edge)


def _radial_extent(poly: np.ndarray) -> tuple[float, float]:
    """(nearest, farthest) distance of a convex footprint from the mast."""
    near = float(_polygon_distance(poly, np.zeros((1, 2)))[0])
    return near, float(np.linalg.norm(poly, axis=1).max())


def lifting_paths(runs: Sequence[RunEval], path: Path, worlds: str | Path | None = None,
                  n_lifts: int = 4) -> str | None:
    """Figs. 8-9: each method's load path for a few lifts, top view (x-y) and side view (radius-height)."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    paths = {r.label: r.paths() for r in runs}
    if all(p is None for p in paths.values()):
        return f"no run has {PATHS_FILE}"
    ws, why = _load_worlds(runs, worlds)
    lifts = _pick_lifts(runs, n_lifts)
    fig, axes = _figure(len(lifts), 2, (12, 4.6 * len(lifts)))
    colours = [f"C{i}" for i in range(len(runs))]
    for row, (wid, tid, rep) in enumerate(lifts):
        top, side = axes[row, 0], axes[row, 1]
        visited = []
        for colour, r in zip(colours, runs):
            p = paths[r.label]
            if p is None:
                continue
            q = p[(p["world_id"] == wid) & (p["task_id"] == tid) & (p["repeat"] == rep)].sort_values("step")
            if q.empty:
                continue
            outcome = r.trials.loc[(r.trials["world_id"] == wid) & (r.trials["task_id"] == tid)
                                   & (r.trials["repeat"] == rep), "outcome"]
            label = f"{r.label} ({outcome.iloc[0] if len(outcome) else '?'})"
            top.plot(q["x"], q["y"], "-", color=colour, lw=1.6, label=label)
            side.plot(q["r"], q["h"], "-", color=colour, lw=1.6, label=label)
            visited.append(q[["x", "y"]].to_numpy())
            start, end = q.iloc[0], q.iloc[-1]
            top.plot(start["x"], start["y"], "o", color="k", ms=5)
            side.plot(start["r"], start["h"], "o", color="k", ms=5)
            top.plot(end["x"], end["y"], "s", color=colour, ms=4)
        if ws is not None:
            world = ws.world(wid)
            task = next(t for t in ws.tasks_of(wid) if t.task_id == tid)
            goal = (task.goal[1] * np.cos(task.goal[0]), task.goal[1] * np.sin(task.goal[0]))
            tol = float(runs[0].protocol.get("goal_tolerance", 1.0))
            top.add_patch(Circle(goal, tol, fill=False, color="green", lw=1.5, label=f"goal ({tol:g} m)"))
            side.plot(task.goal[1], task.goal[2], "*", color="green", ms=12, label="goal")
            xy = np.concatenate(visited) if visited else np.array([goal])
            for poly, height, dyn in _footprints(world):
                style = dict(facecolor="orange" if dyn else "0.6", alpha=0.25 if dyn else 0.6,
                             edgecolor="darkorange" if dyn else "0.3", lw=0.8)
                top.add_patch(Polygon(poly, closed=True, **style))
                if _polygon_distance(poly, xy).min() <= SIDE_VIEW_REACH:  # beside some path
                    near, far = _radial_extent(poly)
                    side.add_patch(Rectangle((near, 0.0), far - near, height, **style))
        top.plot(0, 0, "k^", ms=8)
        top.set(aspect="equal", xlabel="x (m)", ylabel="y (m)",
                title=f"world {wid}, task T{tid + 1}, repeat {rep}: top view")
        side.set(xlabel="radius r (m)", ylabel="load height h (m)", xlim=(0, None), ylim=(0, None),
                 title=f"side view (obstacles within {SIDE_VIEW_REACH:g} m of a path)")
        top.autoscale_view()
        side.autoscale_view()
        for ax in (top, side):
            ax.grid(alpha=0.3)
        top.legend(fontsize=7, loc="best")
    note = "" if ws is not None else f" (obstacles not drawn: {why})"
    fig.suptitle("Lifting paths of the methods (paper Figs. 8-9)" + note)
    fig.savefig(path, dpi=100)
    return None
