"""The README's results section, rendered from the committed reference reports.

Every figure in the section between the `results` markers of README.md comes from a `crane compare`
report (`reports/reference*/table.csv`) or from the reference runs' `evals.parquet`, so the README
says what the committed artifacts hold and nothing else. `scripts/reference.sh` makes both.

    python scripts/readme_results.py           # rewrite the section in README.md
    python scripts/readme_results.py --check   # exit 1 if README.md differs from the reports
    python scripts/readme_results.py --print   # the section on stdout

Rows are found by run name (`hybrid-td3`, `td3`, `dueling-dqn`, `grid`; the HER ablation's
`hybrid-td3-her-near`, `hybrid-td3-her-none`; `hybrid-td3-priority` where the default hybrid uses
another HER strategy; a pooled row carries its seeds' common name) and labelled with the method its
report names (the HER strategy from the runs' configs), so a report with other rows renders the same.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- results:begin (scripts/readme_results.py) -->", "<!-- results:end -->"
LEARNED = ("hybrid-td3", "hybrid-td3-priority", "td3", "dueling-dqn")
HYBRIDS = ("hybrid-td3", "hybrid-td3-priority")
SUFFIX = {"td3": " (continuous)", "dueling-dqn": " (Guo et al.)", "grid": " (full knowledge)"}
REPORTS = {"test": "reference", "suite": "reference-suite", "shield": "reference-shield",
           "suite_shield": "reference-suite-shield", "her": "reference-her-ablation",
           "her_suite": "reference-her-ablation-suite"}
REQUIRED = ("test", "suite", "her")
FIGURES = (("reference-her-ablation/figures/learning_curves.png", "learning curves of the HER ablation",
            "Learning curves of the HER ablation: success per epoch on the training episodes (left) and on "
            "the held-out lifts (right); a pooled row shows its seeds' mean with a min-max band."),
           ("reference/figures/lifting_paths.png", "lifting paths",
            "Lifting paths (Figs. 8-9 counterpart) on lifts where the methods' outcomes differ, top and side "
            "view; the legends name each method's outcome, the start and end markers, buildings and truck "
            "corridors."),
           ("reference/figures/path_length_per_task.png", "path length per lift",
            "Path length per lift and site (Fig. 6 counterpart) over solved repeats; hatched stubs mark lifts "
            "a method never solved."))


class ReportError(Exception):
    """A report the section needs is missing or lacks a row or column."""


# ---------------------------------------------------------------------------------------- reading
def read_table(reports: Path, name: str) -> pd.DataFrame:
    path = reports / name / "table.csv"
    try:
        table = pd.read_csv(path, dtype={"seed_rates": str})
    except FileNotFoundError:
        raise ReportError(f"{path} is missing: run scripts/reference.sh (or its crane compare lines)") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise ReportError(f"{path} is not a crane compare table ({e})") from None
    needed = {"run", "method", "seeds", "seed_rates", "success_rate", "ci95_low", "ci95_high", "diff", "diff_ci95_low",
              "diff_ci95_high", "signed_rank_p", "path_length", "switches", "drive_events", "steps",
              "decision_ms_mean", "planning_ms", "common_solved_trials", "lifts", "world_sets"}
    missing = needed - set(table.columns)
    if missing:
        raise ReportError(f"{path} lacks the columns {', '.join(sorted(missing))}: not a crane compare table")
    # A suite row is named run/suite, a shielded one run/eval-shield: the method is the run.
    table.index = [str(r).split("/")[0] for r in table["run"]]
    return table[~table.index.duplicated()]


def read_reports(reports: Path) -> dict[str, pd.DataFrame]:
    tables = {}
    for key, name in REPORTS.items():
        try:
            tables[key] = read_table(reports, name)
        except ReportError:
            if key in REQUIRED:
                raise
    for key in REQUIRED:
        if "hybrid-td3" not in tables[key].index:
            raise ReportError(f"{reports / REPORTS[key] / 'table.csv'} has no hybrid-td3 row")
    return tables


def run_folders(runs: Path, name: str, seed_list: str) -> list[Path]:
    """The reference run(s) behind one report row: its seeds' folders NAME-s0, NAME-s1, ... or, for a
    single-seed row, runs/reference/NAME itself where it exists (the layout before the seeds)."""
    seeds = [int(x) for x in str(seed_list).split() if x.isdigit()]
    if len(seeds) == 1 and (runs / name).is_dir():
        return [runs / name]
    return [runs / f"{name}-s{s}" for s in seeds if (runs / f"{name}-s{s}").is_dir()]


def seed_mean_curve(folders: list[Path]) -> pd.Series | None:
    """Held-out success per epoch, the mean over the seeds that reached that epoch."""
    curves = []
    for f in folders:
        path = f / "evals.parquet"
        if path.exists():
            ev = pd.read_parquet(path, columns=["epoch", "eval_success"])
            curves.append(ev.set_index("epoch")["eval_success"])
    if not curves:
        return None
    return pd.concat(curves, axis=1).mean(axis=1).sort_index()


# ---------------------------------------------------------------------------------------- format
def pct(v: float) -> str:
    return f"{100 * v:.1f}%"


def pts(v: float) -> str:
    return f"{100 * v:+.1f}"


def p_value(p: float) -> str:
    return f"p {p:.0e}" if p < 1e-3 else f"p {p:.2g}"


def interval(row: pd.Series) -> str:
    return f"[{pct(row.ci95_low)}, {pct(row.ci95_high)}]"


def vs_first(row: pd.Series) -> str:
    if pd.isna(row["diff"]):
        return "-"
    return f"{pts(row['diff'])} [{pts(row.diff_ci95_low)}, {pts(row.diff_ci95_high)}], {p_value(row.signed_rank_p)}"


def per_seed(row: pd.Series) -> str:
    return " / ".join(pct(float(v)) for v in str(row.seed_rates).split())


def label(t: pd.DataFrame, name: str) -> str:
    """The method the report names for the row (e.g. "hybrid-td3 (HER priority)"), with what a reader
    of the paper knows the baselines as."""
    return str(t.loc[name, "method"]) + SUFFIX.get(name, "")


def her_of(t: pd.DataFrame, name: str) -> str | None:
    m = re.search(r"\(HER (\w+)\)", str(t.loc[name, "method"]))
    return m.group(1) if m else None


def q1_note(table: pd.DataFrame) -> str:
    """Said when a report's rows are evaluations that chose the operation by Q1 alone (folders NAME-q1:
    runs trained before the greedy choice read both critics, compared on that rule)."""
    if any(str(r).endswith("-q1") for r in table["run"]):
        return "; every row chooses its operation by Q1 alone, the rule its runs were trained and evaluated under"
    return ""


def seeds_note(table: pd.DataFrame) -> str:
    counts = sorted({int(s) for name, s in table["seeds"].items() if name in LEARNED})
    if counts == [1]:
        return "one seed per learned method"
    span = f"{counts[0]} to {counts[-1]}" if len(counts) > 1 else f"{counts[0]}"
    return f"{span} seeds per learned method, pooled"


# ---------------------------------------------------------------------------------------- tables
def table1(t: pd.DataFrame) -> list[str]:
    out = ["| method | seeds | success [95% CI] | per seed | vs hybrid-td3 [95% CI], signed-rank p | path (m) "
           "| switches | drive events | steps | decision (ms) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name in (*LEARNED, "grid"):
        if name not in t.index:
            continue
        r = t.loc[name]
        success = pct(r.success_rate) + " " + interval(r)
        success = f"**{success}**" if name == "hybrid-td3" else success
        ms = f"{r.decision_ms_mean:.2f}" if r.decision_ms_mean >= 0.01 else f"{r.decision_ms_mean:.2g}"
        out.append(f"| {label(t, name)} | {int(r.seeds)} | {success} | {per_seed(r)} | {vs_first(r)} | "
                   f"{r.path_length:.2f} | {r.switches:.2f} | {r.drive_events:.2f} | {r.steps:.2f} | {ms} |")
    n = int(t["common_solved_trials"].iloc[0])
    out += ["", f"Means over the {n} trials every row solved (the paper's fairness rule)."]
    return out


def success_table(t: pd.DataFrame, names: tuple[str, ...]) -> list[str]:
    first = t.index[0]
    out = [f"| method | success [95% CI] | per seed | vs {first} [95% CI], signed-rank p |", "|---|---|---|---|"]
    for name in names:
        if name in t.index:
            r = t.loc[name]
            out.append(f"| {label(t, name)} | {pct(r.success_rate)} {interval(r)} | {per_seed(r)} | {vs_first(r)} |")
    return out


# ---------------------------------------------------------------------------------------- claims
def lead(t: pd.DataFrame, others: list[str]) -> tuple[str, str]:
    """Whether hybrid-td3 (the first row) beats each of `others`: verdict and the figures."""
    lows = [-t.loc[o].diff_ci95_high for o in others]
    gaps = [-t.loc[o]["diff"] for o in others]
    figures = ", ".join(f"{pts(-t.loc[o]['diff'])} points over {o} [{pts(-t.loc[o].diff_ci95_high)}, "
                        f"{pts(-t.loc[o].diff_ci95_low)}]" for o in others)
    if min(lows) > 0:
        return "yes", figures
    if min(gaps) > 0:
        return "ahead, not settled (an interval reaches 0)", figures
    return "no", figures


def above(r: pd.Series, level: float = 0.8) -> str:
    if r.ci95_low > level:
        return "yes"
    if r.ci95_high < level:
        return "no"
    return "at the edge"


def first_epoch(curve: pd.Series, level: float) -> int | None:
    hit = curve[curve >= level]
    return None if hit.empty else int(hit.index[0])


def claims(tabs: dict[str, pd.DataFrame], runs: Path) -> list[str]:
    test, suite, her = tabs["test"], tabs["suite"], tabs["her"]
    learned = [n for n in LEARNED if n in test.index and n in suite.index]
    rivals = [n for n in learned if n not in HYBRIDS]
    out = []
    if rivals and test.index[0] == "hybrid-td3" and suite.index[0] == "hybrid-td3":
        v_test, f_test = lead(test, rivals)
        v_suite, f_suite = lead(suite, rivals)
        out.append(f"- **The hybrid has the highest success of the learned methods:** test set {v_test} "
                   f"({f_test}); suite {v_suite} ({f_suite}).")
    h = test.loc["hybrid-td3"]
    hs = suite.loc["hybrid-td3"]
    out.append(f"- **Above 80%:** {above(h)} on the test set ({pct(h.success_rate)} {interval(h)}), "
               f"{above(hs)} on the suite ({pct(hs.success_rate)} {interval(hs)}).")
    if "hybrid-td3-priority" in test.index:  # when the default hybrid is not the paper's HER
        p = test.loc["hybrid-td3-priority"]
        out[-1] = out[-1][:-1] + (f"; the paper's priority HER: {above(p)} ({pct(p.success_rate)} "
                                  f"{interval(p)}).")
    counts = []
    for column, what in (("switches", "switches"), ("drive_events", "drive events")):
        for key, t in (("test set", test), ("suite", suite)):
            per = {n: float(t.loc[n][column]) for n in learned}
            low = min(per, key=per.get)
            listed = ", ".join(f"{n} {v:.2f}" for n, v in sorted(per.items(), key=lambda kv: kv[1]))
            counts.append(f"{what}, {key}: {'the hybrid' if low in HYBRIDS else low} lowest ({listed})")
    out.append("- **Lowest operation complexity** (switches: changes of the set of moving operations, which a "
               "planner moving all drives at once keeps low; drive events: starts, stops and reversals of each "
               "drive): " + "; ".join(counts) + ".")
    if "dueling-dqn" in test.index:
        hp, gp = h.path_length, test.loc["dueling-dqn"].path_length
        verdict = "yes" if hp > gp else "no, shorter"
        out.append(f"- **Path slightly longer than Guo et al.'s (Dueling-DQN):** {verdict} ({hp:.1f} against "
                   f"{gp:.1f} m; suite {hs.path_length:.1f} against {suite.loc['dueling-dqn'].path_length:.1f} m).")
        if "td3" in test.index:
            hs_, gs, ts = h.steps, test.loc["dueling-dqn"].steps, test.loc["td3"].steps
            verdict = "yes" if ts < hs_ < gs else "no"
            out.append(f"- **Fewer steps than Guo et al.'s, more than TD3:** {verdict} ({hs_:.1f} against {gs:.1f} "
                       f"and {ts:.1f}).")
    strategies = {name: her_of(her, name) for name in her.index}
    by_strategy = {v: k for k, v in strategies.items() if v}
    if "none" in by_strategy:
        n = her.loc[by_strategy["none"]]
        verdict = "it fails" if n.success_rate < 0.1 else "it learns, to a lower level"
        out.append(f"- **Without HER training fails:** {verdict} ({pct(n.success_rate)} {interval(n)}, "
                   f"{vs_first(n)} against {label(her, her.index[0])}).")
    curves = {name: seed_mean_curve(run_folders(runs, name, her.loc[name].seed_list))
              for name in her.index if strategies[name]}
    curves = {k: v for k, v in curves.items() if v is not None and len(v)}
    prio = by_strategy.get("priority")
    if prio in curves and len(curves) > 1:
        level = 0.9 * max(float(c.iloc[-5:].mean()) for c in curves.values())
        firsts = {k: first_epoch(c, level) for k, c in curves.items()}
        when = ", ".join(f"{strategies[k]} {'never' if e is None else f'epoch {e}'}" for k, e in firsts.items())
        reached = {k: e for k, e in firsts.items() if e is not None}
        earliest = min(reached.values()) if reached else None
        verdict = ("yes" if firsts[prio] is not None and firsts[prio] == earliest
                   and sum(e == earliest for e in reached.values()) == 1 else "no")
        out.append(f"- **Priority HER converges earliest:** {verdict}: first epoch at which the seeds' mean "
                   f"held-out success reaches {level:.2f} (0.9 of the best final level, the mean of the last 5 "
                   f"epochs): {when}.")
    g = test.loc["grid"] if "grid" in test.index else None
    if g is not None:
        ms = [float(test.loc[n].decision_ms_mean) for n in learned]
        out.append(f"- The grid planner, which knows the whole site, bounds them all ({pct(g.success_rate)}, "
                   f"{g.path_length:.1f} m paths) at {g.planning_ms:.0f} ms of compute per trial, against "
                   f"{min(ms):.1f} to {max(ms):.1f} ms per decision for the learned planners.")
    return out


# ---------------------------------------------------------------------------------------- section
def section(reports: Path, runs: Path) -> str:
    tabs = read_reports(reports)
    test, suite = tabs["test"], tabs["suite"]
    lines = [BEGIN, "",
             f"Generated by `python scripts/readme_results.py` from the reports of `bash scripts/reference.sh` "
             f"({seeds_note(test)}). Intervals are 95% bootstrap intervals over lifts (and seeds, where pooled); "
             "\"vs\" columns are paired over lifts, in points.", "",
             f"**Table 1 counterpart** ({int(test['lifts'].iloc[0])} test lifts, the paper's 600 trials; "
             "`reports/reference`):", "", *table1(test), "",
             f"**Generalisation suite** ({int(suite['world_sets'].iloc[0])} unseen world sets, "
             f"{int(suite['lifts'].iloc[0])} lifts once each; `reports/reference-suite`):", "",
             *success_table(suite, (*LEARNED, "grid")), ""]
    for key, title in (("shield", "**Behind the lidar shield** (Table 1b, beyond the paper; `reports/reference-shield`):"),
                       ("suite_shield", "**The suite behind the shield** (`reports/reference-suite-shield`):")):
        if key in tabs:
            lines += [title, "", *success_table(tabs[key], (*LEARNED, "grid")), ""]
    her = tabs["her"]
    lines += [f"**HER ablation** (Fig. 5 counterpart, hybrid TD3; `reports/reference-her-ablation`{q1_note(her)}):",
              "", *success_table(her, tuple(her.index)), ""]
    if "her_suite" in tabs:
        hs = tabs["her_suite"]
        lines += [f"**HER ablation on the suite** (`reports/reference-her-ablation-suite`{q1_note(hs)}):", "",
                  *success_table(hs, tuple(hs.index)), ""]
    lines += ["Against the paper's claims:", "", *claims(tabs, runs), ""]
    for rel, alt, caption in FIGURES:
        if (reports / rel).exists():
            lines += [f"![{alt}](reports/{rel})", "", caption, ""]
    lines.append(END)
    return "\n".join(lines)


def splice(readme: str, text: str) -> str:
    if readme.count(BEGIN) != 1 or readme.count(END) != 1 or readme.index(BEGIN) > readme.index(END):
        raise ReportError("README.md has no single results section between the markers "
                          f"{BEGIN!r} and {END!r}")
    head, rest = readme.split(BEGIN)
    return head + text + rest.split(END, 1)[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if README.md's section differs from the reports")
    ap.add_argument("--print", action="store_true", help="write the section to stdout, README.md untouched")
    ap.add_argument("--root", type=Path, default=ROOT, help="the checkout (README.md, reports/, runs/reference/)")
    args = ap.parse_args(argv)
    readme_path = args.root / "README.md"
    try:
        text = section(args.root / "reports", args.root / "runs" / "reference")
        if args.print:
            print(text)
            return 0
        readme = readme_path.read_text()
        new = splice(readme, text)
    except (ReportError, OSError) as e:
        print(f"readme_results: {e}", file=sys.stderr)
        return 2
    if args.check:
        if new != readme:
            print("readme_results: README.md's results section differs from the reports: run "
                  "python scripts/readme_results.py", file=sys.stderr)
            return 1
        return 0
    if new != readme:
        tmp = readme_path.with_suffix(".md.tmp")
        tmp.write_text(new)
        tmp.replace(readme_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
