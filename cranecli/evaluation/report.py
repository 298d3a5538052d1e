"""`crane compare`: the paper's Table 1 and figures from several runs' evaluations.

Rows are configurations: runs whose training configs differ only in the seed (and torch threads)
are pooled into one row. Statistics, honestly (evaluation/stats.py): the success rate with a 95%
bootstrap interval over lifts (over seeds x lifts when pooled, lifts resampled within each world
set), since the repeats of a lift are not independent; each row against the first paired over
lifts (bootstrap interval of the difference, Wilcoxon signed-rank p; a row of the first row's own
run folders evaluated another way, its eval-shield/ say, resamples the seeds of both jointly).
Trial-level figures stay as extra columns, labelled so: the Wilson interval over trials and, between
single-seed rows, the exact McNemar test on paired trials. Every other metric only over the trials
that every compared run solved (the paper's fairness rule: a method that gives up on hard lifts must
not look efficient for it). Runs evaluated on different world sets or protocols are refused: their
lifts are not paired.
"""

from __future__ import annotations

import functools
import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import pandas as pd

from ..artifacts import EVAL_NAMES, atomic_dir, json_object_or_none, read_json_object, sha256_file
from ..errors import CraneError
from .metrics import COMPARED, drive_events, show
from .runner import PATHS_FILE, SUMMARY_FILE, TRIALS_FILE, natural_key
from .stats import LiftMatrix, bootstrap_interval, lift_matrix, paired_test

KEY = ["world_set", "world_id", "task_id", "repeat"]
HEADINGS = ["run", "method", "seeds", "success [95% CI over lifts]", "per seed",
            "vs first [95% CI]", "signed-rank p", "trial-level Wilson", "McNemar p (trials)",
            "b / c"] + [m.column for m in COMPARED]
# The console's table: what fits 80 columns.
CONSOLE_HEADINGS = ["run", "seeds", "success % [95% CI]", "vs 1st", "p", "drives"]
# Config fields that do not make a different configuration (pooled over).
POOLED_FIELDS = ("seed", "torch_threads")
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
    """One run's evaluation as compare reads it: one eval folder, or a suite of them.

    `trials` carries a `world_set` column (the world set's digest), so that lifts of different sets
    never merge; `sets` maps each digest to (its name in the suite, its summary.json)."""

    run_dir: Path
    label: str  # the run folder's name: unique per row even when two runs share an algorithm
    summary: dict[str, Any]  # the first world set's summary.json
    trials: pd.DataFrame
    eval_dir: Path | None = None  # where summary and trials came from; default run_dir/eval
    sets: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)

    @property
    def method(self) -> str:
        name = str((self.summary.get("policy") or {}).get("name", self.label))
        conf = self.config() or {}
        her = (conf.get("her") or {}).get("strategy") if isinstance(conf.get("her"), dict) else None
        return f"{name} (HER {her})" if her and name.startswith("hybrid") else name

    @property
    def protocol(self) -> dict[str, Any]:
        return self.summary.get("protocol") or {}

    @property
    def first_set(self) -> str:
        return str((self.protocol.get("worlds") or {}).get("digest"))

    def config(self) -> dict[str, Any] | None:
        """The run's training config (config.json's `config`), or None for a built-in planner."""
        conf = self.run_config
        return conf["config"] if isinstance(conf.get("config"), dict) else None

    def train_worlds(self) -> str | None:
        worlds = self.run_config.get("train_worlds")
        return str(worlds.get("digest")) if isinstance(worlds, dict) else None

    @functools.cached_property
    def run_config(self) -> dict[str, Any]:
        """The run's config.json, read once ({} for a built-in planner or an unreadable file); a
        run's best/ policy folder reads its run's."""
        own = json_object_or_none(self.run_dir / "config.json")
        if own is None and self.picked_on_validation:
            own = json_object_or_none(self.run_dir.parent / "config.json")
        return own or {}

    @property
    def picked_on_validation(self) -> bool:
        """An evaluation of a run's best/ policy (the epoch its validation picked), not its last."""
        return self.run_dir.name == "best" and (self.run_dir.parent / "config.json").is_file()

    def paths(self) -> pd.DataFrame | None:
        """The first world set's paths.parquet, with the `world_set` column."""
        folder = self.eval_dir or self.run_dir / "eval"
        for digest, (name, _) in self.sets.items():
            if digest == self.first_set:
                folder = folder / name if name else folder
        p = folder / PATHS_FILE
        return pd.read_parquet(p).assign(world_set=self.first_set) if p.is_file() else None


def _read_eval_folder(ev: Path, run_dir: Path) -> tuple[dict[str, Any], pd.DataFrame]:
    """summary.json and trials.parquet of one eval folder, verified against the recorded sha256."""
    try:
        summary = read_json_object(ev / SUMMARY_FILE)
        recorded = (summary.get("files") or {}).get(TRIALS_FILE)
        if recorded is not None and sha256_file(ev / TRIALS_FILE) != recorded:
            raise CraneError(f"{ev / TRIALS_FILE} is not the file `crane eval` wrote (its sha256 "
                             f"differs from summary.json's): run `crane eval` for {run_dir} again")
        trials = pd.read_parquet(ev / TRIALS_FILE)
    except CraneError:
        raise
    except Exception as e:  # json and pyarrow raise several types for damaged files
        raise CraneError(f"the evaluation at {ev} is unreadable ({e}): run `crane eval` for "
                         f"{run_dir} again") from None
    missing = [c for c in KEY[1:] + ["success"] + [m.name for m in COMPARED if not m.optional]
               if c not in trials]
    if missing:
        raise CraneError(f"{ev / TRIALS_FILE} lacks columns {', '.join(missing)}: run `crane eval` "
                         f"for {run_dir} again")
    digest = str(((summary.get("protocol") or {}).get("worlds") or {}).get("digest"))
    trials = trials.assign(world_set=digest)
    if "drive_events" not in trials:
        trials = _fill_drive_events(trials, ev, summary)
    return summary, trials


def _fill_drive_events(trials: pd.DataFrame, ev: Path, summary: dict[str, Any]) -> pd.DataFrame:
    """Evaluations written before the count existed: compute it from their paths.parquet."""
    p = ev / PATHS_FILE
    max_step = ((summary.get("env") or {}).get("crane") or {}).get("max_step")
    if not p.is_file() or max_step is None:
        return trials
    paths = pd.read_parquet(p, columns=["world_id", "task_id", "repeat", "step", "theta", "r", "h"])
    counts = {key: drive_events(g.sort_values("step")[["theta", "r", "h"]].to_numpy(), max_step)
              for key, g in paths.groupby(KEY[1:])}
    return trials.assign(drive_events=[counts.get(k) for k in
                                       zip(trials["world_id"], trials["task_id"], trials["repeat"])])


def _suite_folders(root: Path) -> list[Path]:
    return sorted((p.parent for p in root.rglob(SUMMARY_FILE)), key=natural_key) if root.is_dir() else []


def _is_run_folder(path: Path) -> bool:
    """A run folder (a training's, or a --planner's): its evaluations lie in named subfolders, so it
    is never read as an evaluation itself, which would pool its other evaluations unasked."""
    return any((path / name).exists() for name in ("config.json", "policy.json", *EVAL_NAMES))


def load_run_eval(run_dir: str | Path, eval_name: str = "eval") -> RunEval:
    """Read a run's evaluation, or say which stage to run.

    `run_dir` is a run folder (its `eval_name` subfolder is read: eval, eval-shield, suite or
    suite-shield), or an evaluation folder itself (labelled NAME/FOLDER). A suite folder holds one
    evaluation per world set; its rows are read together, each set its own stratum.
    """
    run_dir = Path(run_dir)
    ev = run_dir / eval_name
    label = run_dir.name or str(run_dir)
    if not ev.is_dir() and ((run_dir / SUMMARY_FILE).is_file()
                            or (not _is_run_folder(run_dir) and _suite_folders(run_dir))):
        ev, run_dir = run_dir, run_dir.parent
        label = f"{run_dir.name}/{ev.name}"
    elif eval_name != "eval":
        label = f"{label}/{eval_name}"
    folders = [ev] if (ev / SUMMARY_FILE).is_file() else _suite_folders(ev)
    if not folders or any(not (f / TRIALS_FILE).is_file() for f in folders):
        raise CraneError(f"no evaluation at {ev}: run `crane eval --policy {run_dir}` first")
    sets: dict[str, tuple[str, dict[str, Any]]] = {}
    frames = []
    for f in folders:
        summary, trials = _read_eval_folder(f, run_dir)
        digest = str(trials["world_set"].iloc[0]) if len(trials) else str(f)
        if digest in sets:
            raise CraneError(f"{ev} holds two evaluations on one world set ({sets[digest][0]} and "
                             f"{f.relative_to(ev)}): keep one")
        sets[digest] = (str(f.relative_to(ev)) if f != ev else "", summary)
        frames.append(trials)
    first = sets[next(iter(sets))][1]
    return RunEval(run_dir, label, first, pd.concat(frames, ignore_index=True), eval_dir=ev, sets=sets)


def check_comparable(runs: Sequence[RunEval]) -> None:
    """Refuse, in one sentence, runs whose trials are not the same situations."""
    if not runs:
        raise CraneError("give at least one evaluated run: `crane compare runs/A runs/B`")
    labels = [r.label for r in runs]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise CraneError(f"runs named {', '.join(dup)} appear twice: compare each run once")
    first = runs[0]
    for r in runs[1:]:
        if set(r.sets) != set(first.sets):
            theirs, ours = ", ".join(sorted(r.sets)), ", ".join(sorted(first.sets))
            raise CraneError(
                f"{r.run_dir} and {first.run_dir} were evaluated on different world sets "
                f"(digest {theirs} vs {ours}): evaluate both on the same --worlds (or --suite) "
                "before comparing them")
        for digest, (_, summary) in r.sets.items():
            mine = summary.get("protocol") or {}
            ref = first.sets[digest][1].get("protocol") or {}
            for key in PROTOCOL_KEYS:
                if mine.get(key) != ref.get(key):
                    raise CraneError(
                        f"{r.run_dir} and {first.run_dir} were evaluated with different protocols "
                        f"({key} {mine.get(key)} vs {ref.get(key)}): rerun `crane eval` "
                        "with the same --trials, --repeats, --seed and --lidar-noise for both")
        if not _same_keys(first.trials, r.trials):
            raise CraneError(f"{r.run_dir} and {first.run_dir} hold different trials although their "
                             "protocols agree: rerun `crane eval` for both")


def _same_keys(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    ka = a[KEY].sort_values(KEY).to_numpy()
    kb = b[KEY].sort_values(KEY).to_numpy()
    return ka.shape == kb.shape and bool((ka == kb).all())


# --------------------------------------------------------------------------- pooling seeds


@dataclass
class Row:
    """One configuration of the table: one run, or the seeds of one config pooled."""

    label: str
    members: list[RunEval]

    @property
    def method(self) -> str:
        return self.members[0].method

    @functools.cached_property
    def matrix(self) -> LiftMatrix:
        return lift_matrix([m.trials for m in self.members])

    @property
    def seeds(self) -> list:
        return [(m.config() or {}).get("seed") for m in self.members]


def pool_key(r: RunEval) -> str:
    """Runs with the same key are seeds of one configuration: the same training config apart from
    POOLED_FIELDS, the same training worlds, method and evaluation (plain or shielded)."""
    conf = r.config()
    if conf is None:
        return json.dumps(["run", r.label])
    stripped = {k: v for k, v in _as_read_now(conf).items() if k not in POOLED_FIELDS}
    shield = (r.summary.get("policy") or {}).get("shield_margin")
    return json.dumps(["config", stripped, r.train_worlds(), r.method, shield,
                       r.eval_dir.name if r.eval_dir else "eval", r.picked_on_validation],
                      sort_keys=True, default=str)


def _as_read_now(conf: dict[str, Any]) -> dict[str, Any]:
    """A config as crane reads it now: without the removed options it holds at their off values and
    with the settings added since at their defaults, so a run saved before an option was removed or
    added pools with one saved after."""
    from ..learn.config import TrainConfig
    from ..world.config import RetiredSetting, without_retired

    try:
        data = without_retired(TrainConfig, conf)
    except RetiredSetting:  # trained with the option on: a configuration of its own
        return conf
    try:  # settings added since the run was saved, at their defaults: it ran with them off
        return TrainConfig.from_dict(data).to_dict()
    except (TypeError, ValueError):
        return data


_SEED_SUFFIX = re.compile(r"-(s|seed)\d+(?=$|/)")


def _row_label(members: list[RunEval]) -> str:
    if len(members) == 1:
        return members[0].label
    stems = {_SEED_SUFFIX.sub("", m.label) for m in members}
    return stems.pop() if len(stems) == 1 else f"{members[0].label} (+{len(members) - 1} seeds)"


def pool_rows(runs: Sequence[RunEval], pool: bool = True) -> list[Row]:
    """Group runs into rows in the order of their first member; refuses a seed given twice."""
    groups: dict[str, list[RunEval]] = {}
    for r in runs:
        groups.setdefault(pool_key(r) if pool else r.label, []).append(r)
    rows = []
    for members in groups.values():
        seeds = [(m.config() or {}).get("seed") for m in members]
        if len(members) > 1 and len(set(map(str, seeds))) < len(seeds):
            raise CraneError(f"{', '.join(str(m.run_dir) for m in members)} have the same config and "
                             "the same seed: they are one run twice, compare one of them")
        rows.append(Row(_row_label(members), members))
    labels = [r.label for r in rows]
    if len(set(labels)) < len(labels):  # two configurations whose names only differ in the seed
        rows = [Row(f"{r.label} [{i}]" if labels.count(r.label) > 1 else r.label, r.members)
                for i, r in enumerate(rows)]
    return rows


def _run_folders(row: Row) -> list[Path]:
    return [m.run_dir.resolve() for m in row.members]


def same_trainings(a: Row, b: Row) -> bool:
    """Whether two rows are the same trainings evaluated two ways: the same run folders (a run's eval/
    and eval-shield/, say), whose seeds a paired test resamples jointly (stats.paired_test)."""
    return sorted(_run_folders(a)) == sorted(_run_folders(b))


def _by_run_folder(row: Row, m: LiftMatrix) -> LiftMatrix:
    """The row's matrix `m` (one row per member) with its rows in run-folder order, so that two rows of
    the same runs align row for row."""
    order = sorted(range(len(row.members)), key=_run_folders(row).__getitem__)
    return replace(m, rates=m.rates[order])


# --------------------------------------------------------------------------- the table


def paired(runs: Sequence[RunEval]) -> pd.DataFrame:
    """One row per trial key, a `success` column per run label (aligned on set, world, task, repeat)."""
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


def comparison_table(runs: Sequence[RunEval], pool: bool = True) -> tuple[pd.DataFrame, int]:
    """Table 1: one row per configuration; and the number of commonly solved trials the means are over."""
    check_comparable(runs)
    rows = pool_rows(runs, pool)
    pairs = paired(runs)
    common = common_solved(runs)
    ref = rows[0]
    ref_m = ref.matrix
    out = []
    for row in rows:
        m = row.matrix
        lo, hi = bootstrap_interval(m)
        n, k = m.trials, int(sum(int(t.trials["success"].sum()) for t in row.members))
        tlo, thi = wilson_interval(k, n)
        rec: dict[str, Any] = {
            "run": row.label, "method": row.method, "seeds": len(row.members),
            "seed_list": " ".join(str(s) for s in row.seeds), "lifts": m.rates.shape[1],
            "world_sets": len(set(m.strata)), "trials": n, "successes": k,
            "success_rate": m.success_rate, "ci95_low": lo, "ci95_high": hi,
            "seed_rates": " ".join(f"{v:.3f}" for v in m.seed_rates),
            "trial_ci95_low": tlo, "trial_ci95_high": thi,
            "diff": None, "diff_ci95_low": None, "diff_ci95_high": None, "signed_rank_p": None,
            "lifts_better": None, "lifts_worse": None,
            "mcnemar_b": None, "mcnemar_c": None, "mcnemar_p": None, "same_runs": False}
        if row is not ref:
            rec["same_runs"] = same_trainings(ref, row)
            t = (paired_test(_by_run_folder(ref, ref_m), _by_run_folder(row, m), same_trainings=True)
                 if rec["same_runs"] else paired_test(ref_m, m))
            rec.update({"diff": t.difference, "diff_ci95_low": t.ci95_low, "diff_ci95_high": t.ci95_high,
                        "signed_rank_p": t.wilcoxon_p, "lifts_better": t.lifts_better,
                        "lifts_worse": t.lifts_worse})
            if len(row.members) == 1 and len(ref.members) == 1:  # trials pair only seed to seed
                base = pairs[ref.members[0].label].to_numpy(bool)
                ok = pairs[row.members[0].label].to_numpy(bool)
                b, c = int((base & ~ok).sum()), int((~base & ok).sum())
                rec.update({"mcnemar_b": b, "mcnemar_c": c, "mcnemar_p": mcnemar_exact(b, c)})
        solved = pd.concat([r.trials for r in row.members]).merge(common, on=KEY, how="inner")
        for col in (m.name for m in COMPARED):
            vals = pd.to_numeric(solved[col], errors="coerce") if col in solved else pd.Series(dtype=float)
            rec[col] = float(vals.mean()) if len(vals) and vals.notna().all() else float("nan")
        out.append(rec)
    table = pd.DataFrame(out)
    for col in ("mcnemar_b", "mcnemar_c", "lifts_better", "lifts_worse"):
        table[col] = table[col].astype("Int64")  # counts, blank for the reference row
    return table, len(common)


def markdown_table(table: pd.DataFrame, n_common: int) -> str:
    """The table as GitHub markdown, with what its columns mean under it."""
    lines = ["| " + " | ".join(HEADINGS) + " |", "|" + "---|" * len(HEADINGS)]
    for row in format_rows(table):
        lines.append("| " + " | ".join(row) + " |")
    first = table["run"].iloc[0]
    lifts, sets = int(table["lifts"].iloc[0]), int(table["world_sets"].iloc[0])
    lines += ["", f"Success rate over all trials of a row's seeds, with its 95% percentile "
                  f"bootstrap interval over the {lifts} lifts (world, task) of {sets} world "
                  f"set{'s' if sets > 1 else ''} (lifts resampled within each set; and over the "
                  f"row's seeds when it pools several): the repeats of a lift are not independent. "
                  f"Per seed: each seed's success rate. vs first: the row's success rate minus "
                  f"{first}'s, paired over lifts, with its bootstrap interval (\"same runs\": the row "
                  f"is {first}'s own runs evaluated another way, so their seeds are resampled jointly); "
                  f"signed-rank p: "
                  f"Wilcoxon test over lifts of the per-lift rate differences. Trial-level columns "
                  f"(Wilson interval over trials, exact McNemar test on paired trials between "
                  f"single-seed rows, b = trials only {first} solved, c = only the row's) treat "
                  f"trials as independent and are too narrow. {_metric_list()} are means "
                  f"over the {n_common} trials that every run solved (the paper's fairness rule)."]
    return "\n".join(lines) + "\n"


def _metric_list() -> str:
    """The compared metrics in words: 'Steps (transportation time), path length (m), ... and ...'."""
    words = [f"{m.label} ({', '.join(x for x in (m.explain, m.unit) if x)})" if m.explain or m.unit
             else m.label for m in COMPARED]
    text = ", ".join(words[:-1]) + " and " + words[-1]
    return text[0].upper() + text[1:]


def _pct(v: Any, signed: bool = False) -> str:
    if v is None or pd.isna(v):
        return "-"
    return f"{v:+.1%}" if signed else f"{v:.1%}"


def format_rows(table: pd.DataFrame) -> list[list[str]]:
    """Rows of display strings under HEADINGS (the markdown's)."""
    out = []
    for _, r in table.iterrows():
        first = r["diff"] is None or pd.isna(r["diff"])
        mc = r["mcnemar_p"]
        cells = [str(r["run"]), str(r["method"]), str(int(r["seeds"])),
                 f"{_pct(r['success_rate'])} [{_pct(r['ci95_low'])}, {_pct(r['ci95_high'])}]",
                 str(r["seed_rates"]),
                 "-" if first else f"{_pct(r['diff'], True)} [{_pct(r['diff_ci95_low'], True)}, "
                                   f"{_pct(r['diff_ci95_high'], True)}]"
                                   + (" same runs" if r["same_runs"] else ""),
                 "-" if first else f"{r['signed_rank_p']:.3g}",
                 f"[{_pct(r['trial_ci95_low'])}, {_pct(r['trial_ci95_high'])}]",
                 "-" if mc is None or pd.isna(mc) else f"{mc:.3g}",
                 "-" if mc is None or pd.isna(mc) else f"{int(r['mcnemar_b'])} / {int(r['mcnemar_c'])}"]
        cells += [show(r[m.name]) for m in COMPARED]
        out.append(cells)
    return out


def console_rows(table: pd.DataFrame) -> list[list[str]]:
    """Rows under CONSOLE_HEADINGS: the headline columns only."""
    out = []
    for _, r in table.iterrows():
        first = r["diff"] is None or pd.isna(r["diff"])
        out.append([str(r["run"]), str(int(r["seeds"])),
                    f"{100 * r['success_rate']:.1f} [{100 * r['ci95_low']:.1f}, {100 * r['ci95_high']:.1f}]",
                    "-" if first else f"{100 * r['diff']:+.1f}",
                    "-" if first else f"{r['signed_rank_p']:.2g}", show(r["drive_events"])])
    return out


# --------------------------------------------------------------------------- the report


@dataclass
class Report:
    table: pd.DataFrame
    n_common: int
    out_dir: Path
    figures: list[str]
    skipped: list[str]  # figures not drawn, with why


REPORT_MARKER = ".crane-report"  # written into every report folder: compare replaces only those
REPORT_FILES = {"table.md", "table.csv", "figures", REPORT_MARKER}


def check_report_target(out_dir: Path) -> None:
    """Refuse an --out that is a file or a folder holding anything but a report compare wrote."""
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise CraneError(f"--out {out_dir} is a file: give a folder for the report")
    names = {p.name for p in out_dir.iterdir()}
    if names and REPORT_MARKER not in names and not names <= REPORT_FILES:
        raise CraneError(f"--out {out_dir} holds files that are not a crane report "
                         f"({', '.join(sorted(names - REPORT_FILES)[:3])}): choose another folder")


def figure_views(rows: Sequence[Row]) -> list[RunEval]:
    """Per row its first seed's evaluation on the first world set, labelled by the row (and, for a
    pooled row, the seed shown): what the per-task and path figures draw (they show situations,
    not statistics)."""
    out = []
    for row in rows:
        m = row.members[0]
        first = m.trials[m.trials["world_set"] == m.first_set]
        label = row.label
        if len(row.members) > 1:
            label += f", seed {(m.config() or {}).get('seed', '?')} shown"
        out.append(RunEval(m.run_dir, label, m.summary, first, m.eval_dir, m.sets))
    return out


def write_report(runs: Sequence[RunEval], out_dir: str | Path,
                 worlds: str | Path | None = None, pool: bool = True) -> Report:
    """table.md, table.csv and figures/*.png into out_dir, all or nothing.

    `worlds` overrides the world set the path figure draws obstacles from (by default the one
    recorded in the runs' summary.json, if it is still there with the same digest).
    """
    out_dir = Path(out_dir)
    check_report_target(out_dir)
    table, n_common = comparison_table(runs, pool)
    rows = pool_rows(runs, pool)
    views = figure_views(rows)
    drawn, skipped = [], []
    with atomic_dir(out_dir) as tmp:
        (tmp / REPORT_MARKER).write_text("written by crane compare\n")
        (tmp / "table.md").write_text(markdown_table(table, n_common))
        table.assign(common_solved_trials=n_common).to_csv(tmp / "table.csv", index=False)
        fig_dir = tmp / "figures"
        fig_dir.mkdir()
        for name, why in (("learning_curves.png", lambda f: learning_curves(rows, f)),
                          ("path_length_per_task.png", lambda f: path_length_per_task(views, f)),
                          ("lifting_paths.png", lambda f: lifting_paths(views, f, worlds))):
            reason = why(fig_dir / name)
            (skipped.append(f"{name}: {reason}") if reason else drawn.append(f"figures/{name}"))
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
    conf = json_object_or_none(run_dir / "config.json") or {}
    if isinstance(conf.get("config"), dict):  # crane train's config.json
        conf = conf["config"]
    her = conf.get("her")
    if isinstance(her, dict):
        her = her.get("strategy")
    return f" (HER {her})" if isinstance(her, str) else ""


def _read_parquet(path: Path) -> pd.DataFrame | None:
    try:
        return pd.read_parquet(path) if path.is_file() else None
    except Exception:  # an unreadable metrics file only costs its curve
        return None


def _held_out_name(run_dir: Path, evals: pd.DataFrame | None = None) -> str:
    """What the per-epoch evaluation of a run ran on, in words (`validation worlds, 60 lifts`)."""
    worlds = (json_object_or_none(run_dir / "config.json") or {}).get("eval_worlds")
    if isinstance(worlds, dict):
        where = Path(str(worlds.get("path", "")))
        name = "validation worlds" if where.name == "val" else f"{where.name or '?'} worlds"
    else:
        name = "held-out worlds"
    if evals is not None and "eval_trials" in evals and evals["eval_trials"].notna().any():
        name += f", {int(evals['eval_trials'].median())} lifts"
    return name


def _per_epoch(frames: list[pd.Series]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Epochs every member reached, with the mean, min and max over members."""
    df = pd.concat(frames, axis=1).dropna()
    v = df.to_numpy(dtype=float)
    return df.index.to_numpy(), v.mean(axis=1), v.min(axis=1), v.max(axis=1)


def _shielded(m: RunEval) -> bool:
    return (m.summary.get("policy") or {}).get("shield_margin") is not None


def _planner(m: RunEval) -> bool:
    """A planner evaluated as it is (grid, a user's module:factory): no policy files were read."""
    return not (m.summary.get("policy") or {}).get("inputs")


def _training_record(m: RunEval) -> tuple[pd.Series | None, pd.Series | None, str, tuple[str, str]]:
    """(training success per epoch, held-out success per epoch, what the held-out set is, the
    digests of the two files) of one run's training; None where its folder holds no record."""
    train = held = None
    where = ""
    df = _read_parquet(m.run_dir / METRICS_FILE)
    if df is not None and {"epoch", "success"} <= set(df.columns):
        groups = _metric_groups(df)
        g = groups.get("train", next(iter(groups.values())))
        train = g.groupby("epoch")["success"].mean()
    ev = _read_parquet(m.run_dir / EVALS_FILE)
    if ev is not None and {"epoch", "eval_success"} <= set(ev.columns):
        held = ev.set_index("epoch")["eval_success"]
        where = _held_out_name(m.run_dir, ev)
    ident = tuple(sha256_file(m.run_dir / f) if (m.run_dir / f).is_file() else "" for f in
                  (METRICS_FILE, EVALS_FILE))
    return train, held, where, ident


def learning_curves(rows: Sequence[Row], path: Path) -> str | None:
    """Fig. 5, two panels: success per epoch on the training episodes (exploring, training worlds)
    and on the per-epoch held-out evaluation (deterministic policy, the run's evaluation worlds).
    A row that pools seeds is drawn as the mean over its seeds with a min-max band. A shielded
    evaluation adds no curve (the shield acts at decision time; the training is the plain run's),
    and a training that two rows share is drawn once."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    curves: list[dict[str, Any]] = []
    by_ident: dict[tuple, dict[str, Any]] = {}
    no_record, shielded, planners = [], [], []
    for i, row in enumerate(rows):
        if all(_shielded(m) for m in row.members):
            shielded.append(row.label)
            continue
        recs = [_training_record(m) for m in row.members]
        train = [r[0] for r in recs if r[0] is not None]
        held = [r[1] for r in recs if r[1] is not None]
        if not train and not held:
            (planners if all(_planner(m) for m in row.members) else no_record).append(row.label)
            continue
        ident = tuple(r[3] for r in recs)
        if ident in by_ident:  # the same training as an earlier row (another export of it)
            by_ident[ident]["also"].append(row.label)
            continue
        base = _SEED_SUFFIX.sub("", re.sub(r" \(\+\d+ seeds\)$", "", row.label)) \
            if len(row.members) > 1 else row.label
        curve = {"colour": f"C{i}", "label": f"{base}{_her_label(row.members[0].run_dir)}",
                 "n": len(row.members), "train": train, "held": held, "also": [],
                 "where": sorted({r[2] for r in recs if r[2]})}
        by_ident[ident] = curve
        curves.append(curve)
    if not curves:
        if shielded and not no_record:  # planners aside
            return ("every row is a shielded evaluation: the shield acts at decision time, so the "
                    "training curves are those of the plain runs' report")
        return f"no run has a readable {METRICS_FILE} or {EVALS_FILE} with per-epoch success"
    wheres = {w for c in curves for w in c["where"]}
    one_where = len(wheres) == 1
    fig, axes = _figure(1, 2, (13, 5.4))
    train_ax, held_ax = axes[0]
    handles = []
    for c in curves:
        for ax, series in ((train_ax, c["train"]), (held_ax, c["held"])):
            if not series:
                continue
            x, mean, lo, hi = _per_epoch(series)
            ax.plot(x, mean, "-o", color=c["colour"], lw=1.8, ms=2.5)
            if len(series) > 1:
                ax.fill_between(x, lo, hi, color=c["colour"], alpha=0.18, lw=0)
        seeds = f"{c['n']} seeds: mean, band = min-max over seeds" if c["n"] > 1 else "1 seed"
        label = f"{c['label']}, {seeds}"
        if c["also"]:
            label += f" (also {', '.join(c['also'])}: the same training)"
        if not one_where and c["where"]:
            label += f"; held-out on {' / '.join(c['where'])}"
        line = Line2D([], [], color=c["colour"], lw=1.8)
        handles.append(((line, Patch(color=c["colour"], alpha=0.18)) if c["n"] > 1 else line, label))
    train_ax.set(title="Training episodes (exploration on, training worlds)")
    held_ax.set(title="Held-out, per epoch: deterministic policy on "
                + (next(iter(wheres)) if one_where else "each run's evaluation worlds"))
    for ax in (train_ax, held_ax):
        ax.set(xlabel="epoch", ylabel="success rate", ylim=(-0.02, 1.02))
        ax.grid(alpha=0.3)
    notes = []
    if shielded:
        notes.append(f"not drawn, shielded evaluations of a training drawn or reported elsewhere: "
                     f"{', '.join(shielded)}")
    if planners:
        notes.append(f"not drawn, planners that are not trained: {', '.join(planners)}")
    if no_record:
        notes.append(f"not drawn, policies whose folder holds no training record: {', '.join(no_record)}")
    fig.legend([h for h, _ in handles], [lab for _, lab in handles], loc="outside lower center",
               ncol=1 if len(handles) > 4 else 2, fontsize=8, title="\n".join(notes) or None,
               title_fontsize=7.5, frameon=False)
    fig.suptitle("Learning curves (paper Fig. 5): success rate per epoch")
    fig.savefig(path, dpi=110)
    return None


def _first_set_note(runs: Sequence[RunEval]) -> str:
    """For a suite: which of its world sets the per-lift and path figures show."""
    sets = runs[0].sets if runs else {}
    if len(sets) <= 1:
        return ""
    name = sets.get(runs[0].first_set, ("", {}))[0] or "the first"
    return f"\nworld set {name}, the first of the {len(sets)} evaluated"


def path_length_per_task(runs: Sequence[RunEval], path: Path) -> str | None:
    """Fig. 6: mean path length of solved trials per task, grouped by environment; whiskers
    min-max; a lift a method never solved is a hatched stub in its colour."""
    from matplotlib.patches import Patch

    frames = [r.trials.assign(run=r.label) for r in runs]
    df = pd.concat(frames, ignore_index=True)
    ok = df[df["success"]]
    if ok.empty:
        return "no method solved any trial"
    repeats = int(df.groupby(["run", "world_id", "task_id"]).size().max())
    worlds = sorted(df["world_id"].unique())
    cols = min(3, len(worlds))
    rows = -(-len(worlds) // cols)
    fig, axes = _figure(rows, cols, (5.0 * cols, 3.6 * rows + 0.8))
    width = 0.8 / len(runs)
    for i, wid in enumerate(worlds):
        ax = axes[i // cols, i % cols]
        tasks = sorted(df.loc[df["world_id"] == wid, "task_id"].unique())
        x = np.arange(len(tasks))
        never = []
        for j, r in enumerate(runs):
            g = ok[(ok["world_id"] == wid) & (ok["run"] == r.label)].groupby("task_id")["path_length"]
            stats = g.agg(["mean", "min", "max"]).reindex(tasks)
            mean = stats["mean"].to_numpy(dtype=float)
            err = np.vstack([mean - stats["min"].to_numpy(dtype=float),
                             stats["max"].to_numpy(dtype=float) - mean])
            err = np.maximum(np.nan_to_num(err), 0.0)  # a mean of equal values may round past them
            xs = x + (j - (len(runs) - 1) / 2) * width
            ax.bar(xs, np.nan_to_num(mean), width, yerr=err, capsize=2, color=f"C{j}",
                   error_kw={"lw": 0.8})
            never.append((xs[np.isnan(mean)], f"C{j}"))
        stub = 0.07 * ax.get_ylim()[1]  # visible at any scale of the panel
        for xs, colour in never:
            ax.bar(xs, np.full(len(xs), stub), width, facecolor="white", edgecolor=colour,
                   hatch="xxxx", lw=0.8)
        ax.set_xticks(x, [f"T{t + 1}" for t in tasks], fontsize=8)
        ax.set(title=f"ENV{i + 1} (world {wid})", ylabel="path length (m)")
        ax.grid(axis="y", alpha=0.3)
    for k in range(len(worlds), rows * cols):
        axes[k // cols, k % cols].set_visible(False)
    handles = [Patch(color=f"C{j}", label=r.label) for j, r in enumerate(runs)]
    handles.append(Patch(facecolor="white", edgecolor="0.3", hatch="xxxx",
                         label="not solved (its one trial failed)" if repeats == 1 else
                         f"never solved (none of its {repeats} repeats reached the goal)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 6), fontsize=8,
               frameon=False)
    fig.suptitle("Path length per lift (task) and environment, mean over solved repeats; "
                 "whiskers span min-max (paper Fig. 6)" + _first_set_note(runs))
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
    """Up to n (world, task, repeat) of the first repeat: first lifts where some method reached the
    goal and another did not, then lifts whose failures differ (collision vs timeout), then the rest
    (all reached before all failed); within each tier spread over worlds."""
    drawn = [r for r in runs if r.paths() is not None] or list(runs)
    out = None
    for r in drawn:
        col = r.trials[KEY + ["outcome"]].rename(columns={"outcome": r.label})
        out = col if out is None else out.merge(col, on=KEY, how="inner")
    p = out[out["repeat"] == out["repeat"].min()].sort_values(KEY)
    labels = [r.label for r in drawn]
    outcomes = p[labels].astype(str)
    reached = (outcomes == "reached").sum(axis=1)
    distinct = outcomes.nunique(axis=1)
    tier = np.where((reached > 0) & (reached < len(labels)), 0,
                    np.where(distinct > 1, 1, np.where(reached == len(labels), 2, 3)))
    p = p.assign(tier=tier).drop_duplicates(subset=["world_id", "task_id"])
    p = p.assign(rank=p.groupby(["tier", "world_id"]).cumcount()).sort_values(["tier", "rank", "world_id"])
    return [tuple(int(v) for v in row) for row in p[KEY[1:]].head(n).to_numpy()]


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


# End of a path by outcome: marker, and what it means in the legend.
END_MARKERS = {"reached": ("s", "end: reached the goal"),
               "collision": ("X", "end: collision (clearance < 0.5 m)"),
               "timeout": ("D", "end: timeout (step limit)")}


def lifting_paths(runs: Sequence[RunEval], path: Path, worlds: str | Path | None = None,
                  n_lifts: int = 4) -> str | None:
    """Figs. 8-9: each method's load path for a few lifts, top view (x-y) and side view
    (radius-height), lifts where the methods' outcomes differ first; each view's legend names
    every line, marker and obstacle drawn in it."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Polygon, Rectangle

    paths = {r.label: r.paths() for r in runs}
    if all(p is None for p in paths.values()):
        return f"no run has {PATHS_FILE}"
    ws, why = _load_worlds(runs, worlds)
    lifts = _pick_lifts(runs, n_lifts)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(18, 5.0 * len(lifts)), constrained_layout=True)
    axes = np.atleast_2d(fig.subplots(len(lifts), 2, squeeze=False, width_ratios=[1.3, 1]))
    colours = [f"C{i}" for i in range(len(runs))]
    static_style = dict(facecolor="0.6", alpha=0.6, edgecolor="0.3", lw=0.8)
    truck_style = dict(facecolor="orange", alpha=0.25, edgecolor="darkorange", lw=0.8)
    tol = float(runs[0].protocol.get("goal_tolerance", 1.0))
    for row, (wid, tid, rep) in enumerate(lifts):
        top, side = axes[row, 0], axes[row, 1]
        visited, lines, ends = [], [], set()
        for colour, r in zip(colours, runs):
            p = paths[r.label]
            if p is None:
                continue
            q = p[(p["world_id"] == wid) & (p["task_id"] == tid) & (p["repeat"] == rep)].sort_values("step")
            if q.empty:
                continue
            outcome = r.trials.loc[(r.trials["world_id"] == wid) & (r.trials["task_id"] == tid)
                                   & (r.trials["repeat"] == rep), "outcome"]
            outcome = str(outcome.iloc[0]) if len(outcome) else "?"
            top.plot(q["x"], q["y"], "-", color=colour, lw=1.6)
            side.plot(q["r"], q["h"], "-", color=colour, lw=1.6)
            lines.append(Line2D([], [], color=colour, lw=1.6, label=f"{r.label}: {outcome}"))
            visited.append(q[["x", "y"]].to_numpy())
            start, end = q.iloc[0], q.iloc[-1]
            marker = END_MARKERS.get(outcome, ("o", ""))[0]
            ends.add(outcome)
            for ax, (a, b), (ea, eb) in ((top, (start["x"], start["y"]), (end["x"], end["y"])),
                                         (side, (start["r"], start["h"]), (end["r"], end["h"]))):
                ax.plot(a, b, "o", color="k", ms=5, zorder=4)
                ax.plot(ea, eb, marker, color=colour, mec="k", mew=0.6, ms=7, zorder=5)
        shown_static = shown_truck = False
        if ws is not None:
            world = ws.world(wid)
            task = next(t for t in ws.tasks_of(wid) if t.task_id == tid)
            goal = (task.goal[1] * np.cos(task.goal[0]), task.goal[1] * np.sin(task.goal[0]))
            # Drawn over the end markers: a reached path ends inside the goal.
            top.add_patch(Circle(goal, tol, fill=False, color="green", lw=1.8, zorder=6))
            side.plot(task.goal[1], task.goal[2], "*", mfc="none", mec="green", mew=1.5, ms=16,
                      zorder=6)
            xy = np.concatenate(visited) if visited else np.array([goal])
            for poly, height, dyn in _footprints(world):
                style = truck_style if dyn else static_style
                top.add_patch(Polygon(poly, closed=True, **style))
                if _polygon_distance(poly, xy).min() <= SIDE_VIEW_REACH:  # beside some path
                    near, far = _radial_extent(poly)
                    side.add_patch(Rectangle((near, 0.0), far - near, height, **style))
                    shown_truck |= dyn
                    shown_static |= not dyn
        top.plot(0, 0, "k^", ms=8)
        start_h = Line2D([], [], ls="", marker="o", color="k", ms=5, label="start")
        end_h = [Line2D([], [], ls="", marker=END_MARKERS[o][0], color="0.85", mec="k", ms=7,
                        label=END_MARKERS[o][1] + ", in the method's colour")
                 for o in END_MARKERS if o in ends]
        top_h = lines + [start_h] + end_h + [Line2D([], [], ls="", marker="^", color="k", ms=8,
                                                    label="crane mast")]
        side_h = lines + [start_h] + end_h
        if ws is not None:
            top_h += [Line2D([], [], ls="", marker="o", ms=10, mfc="none", mec="green", mew=1.5,
                             label=f"goal, {tol:g} m tolerance"),
                      Patch(**static_style, label="static obstacle (building, stack)"),
                      Patch(**truck_style, label="truck corridor: a truck's footprint over its\n"
                                                 "whole back-and-forth line")]
            side_h += [Line2D([], [], ls="", marker="*", mfc="none", mec="green", mew=1.5, ms=12,
                              label="goal")]
            if shown_static:
                side_h.append(Patch(**static_style, label="static obstacle: radial extent x height"))
            if shown_truck:
                side_h.append(Patch(**truck_style, label="truck corridor: radial extent x height"))
        top.set(aspect="equal", xlabel="x (m)", ylabel="y (m)",
                title=f"world {wid}, task T{tid + 1}, repeat {rep}: top view")
        side.set(xlabel="radius r (m)", ylabel="load height h (m)", xlim=(0, None), ylim=(0, None),
                 title=f"side view (obstacles within {SIDE_VIEW_REACH:g} m of a path, all slew angles)")
        top.autoscale_view()
        side.autoscale_view()
        for ax, handles in ((top, top_h), (side, side_h)):
            ax.grid(alpha=0.3)
            ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    note = "" if ws is not None else f" (obstacles not drawn: {why})"
    missing = [r.label for r in runs if paths[r.label] is None]
    if missing:
        note += f"\nno paths recorded (evaluated without paths.parquet): {', '.join(missing)}"
    fig.suptitle("Lifting paths of the methods (paper Figs. 8-9): lifts where their outcomes "
                 "differ first" + _first_set_note(runs) + note)
    fig.savefig(path, dpi=100)
    return None
