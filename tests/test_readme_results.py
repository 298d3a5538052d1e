"""scripts/readme_results.py: the README's results section is what the committed reports hold, pooled
rows and unsettled leads are said as such, and every bad input is one sentence with nothing written."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("readme_results", ROOT / "scripts" / "readme_results.py")
rr = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rr)


def test_readme_section_is_the_committed_reports(capsys):
    assert rr.main(["--check"]) == 0, capsys.readouterr().err


def make_root(tmp_path: Path) -> Path:
    """A checkout with copies of the committed reports' tables and a README holding the markers."""
    for name in rr.REPORTS.values():
        src = ROOT / "reports" / name / "table.csv"
        if src.exists():
            (tmp_path / "reports" / name).mkdir(parents=True)
            shutil.copy(src, tmp_path / "reports" / name / "table.csv")
    (tmp_path / "README.md").write_text(f"# x\n\n{rr.BEGIN}\nold\n{rr.END}\n\n## after\n")
    return tmp_path


def edit(root: Path, report: str, run: str, **values) -> None:
    path = root / "reports" / report / "table.csv"
    t = pd.read_csv(path, dtype={"seed_rates": str})
    for k, v in values.items():
        t.loc[t["run"] == run, k] = v
    t.to_csv(path, index=False)


def test_pooled_row_and_an_interval_reaching_zero(tmp_path):
    root = make_root(tmp_path)
    edit(root, "reference", "hybrid-td3", seeds=3, seed_rates="0.700 0.800 0.900")
    edit(root, "reference", "dueling-dqn", seeds=1, seed_rates="0.603")
    edit(root, "reference", "td3", diff=-0.03, diff_ci95_low=-0.12, diff_ci95_high=0.05)
    assert rr.main(["--root", str(root)]) == 0
    text = (root / "README.md").read_text()
    assert text.startswith("# x\n\n" + rr.BEGIN) and text.endswith(rr.END + "\n\n## after\n")
    assert "| 3 | **83.7% [73.4%, 91.7%]** | 70.0% / 80.0% / 90.0% |" in text
    assert "| 1 | 60.3% [49.0%, 71.2%] | 60.3% |" in text
    assert "1 to 3 seeds per learned method, pooled" in text
    assert "test set ahead, not settled (an interval reaches 0) (+3.0 points over td3 [-5.0, +12.0]" in text
    assert "suite yes (" in text
    # No run folders here: the convergence claim, which reads them, is left out rather than guessed.
    assert "converges earliest" not in text
    assert rr.main(["--root", str(root), "--check"]) == 0


def test_the_committed_runs_give_the_convergence_claim():
    text = rr.section(ROOT / "reports", ROOT / "runs" / "reference")
    assert "**Priority HER converges earliest:**" in text
    # The ablation's committed rows all decide by Q1 (the default's eval-q1 / suite-q1 beside the
    # Q1-era HER runs), and the section says so for both tables.
    assert text.count("every row chooses its operation by Q1 alone") == 2
    assert "**HER ablation on the suite**" in text


@pytest.mark.parametrize("fault", ["missing report", "bad table", "no markers", "stale"])
def test_bad_input_is_one_sentence_and_writes_nothing(tmp_path, capsys, fault):
    root = make_root(tmp_path)
    readme = root / "README.md"
    expected_rc = 2
    if fault == "missing report":
        shutil.rmtree(root / "reports" / "reference-suite")
    elif fault == "bad table":
        (root / "reports" / "reference" / "table.csv").write_text("run,method\nhybrid-td3,x\n")
    elif fault == "no markers":
        readme.write_text("# x\n\nno section here\n")
    else:
        expected_rc = 1
    before = readme.read_bytes()
    args = ["--root", str(root)] + (["--check"] if fault == "stale" else [])
    assert rr.main(args) == expected_rc
    err = capsys.readouterr().err.strip()
    assert err.startswith("readme_results: ") and "\n" not in err and "Traceback" not in err
    assert readme.read_bytes() == before
    assert not list(root.glob("README.md.tmp"))
