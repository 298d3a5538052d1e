"""Write a policy file from a run's last checkpoint with the online or the target weights.

A run's policy.safetensors holds the weights its config names (`policy_weights`, the profiles:
target); the checkpoint holds both. This writes the other choice into a new folder that
`crane eval --policy` takes, to compare the two on the same training:

    python scripts/export_policy.py runs/work/hybrid-td3-s0 --weights online --out runs/work/hybrid-td3-s0-online
    crane eval --policy runs/work/hybrid-td3-s0-online --suite data/suite

The folder must not exist (nothing is replaced); it appears whole or not at all, with the run's
config.json and the weights noted.
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
from dataclasses import replace
from pathlib import Path

from cranecli.artifacts import atomic_dir, read_json_object
from cranecli.errors import CraneError
from cranecli.learn.agents import make_agent
from cranecli.learn.config import POLICY_WEIGHTS, load_config
from cranecli.learn.policy import save_policy
from cranecli.learn.trainer import load_modules, read_checkpoint_state


def export(run: Path, weights: str, out: Path) -> Path:
    """Build the agent from the checkpoint, then write `out` whole or not at all."""
    if out.exists():
        raise FileExistsError(f"{out} exists: name a new folder")
    last = run / "checkpoints" / "last"
    meta = read_checkpoint_state(last / "state.json")
    cfg = replace(load_config(meta["config"], str(last / "state.json")), policy_weights=weights)
    agent = make_agent(cfg)
    load_modules(agent, last / "agent.pt")
    run_config = read_json_object(run / "config.json")
    run_config["exported"] = {"from": str(run), "weights": weights, "episodes": meta["episode"]}
    with atomic_dir(out) as tmp:  # out does not exist: nothing is replaced
        save_policy(agent, tmp, {"episodes": meta["episode"], "exported_from": str(run)}, weights)
        (tmp / "config.json").write_text(json.dumps(run_config, indent=2) + "\n")
    return out / "policy.safetensors"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--weights", choices=POLICY_WEIGHTS, required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    try:
        print(export(args.run, args.weights, args.out))
    except (OSError, ValueError, KeyError, RuntimeError, CraneError, pickle.UnpicklingError) as e:
        print(f"cannot export {args.run}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
