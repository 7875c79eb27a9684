"""Convert the shipped SB3 PPO policies (model .zip + VecNormalize .pkl) to policy files.

Run from the repository root with the ``[rl]`` extra installed::

    python scripts/convert_shipped_ppo.py

Writes ``oasmc_gym/agents/shipped/ppo-<env_id>.npz``; each file's training
record names the zip and statistics it was converted from (with their SHA-256),
and carries that env's entry of ``oasmc_gym/bench/policies/training_summary.json``
(the training seeds, budgets and the validation cost of the shipped run) and the
PPO hyperparameters it was trained with.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from oasmc_gym.agents.export import export_sb3
from oasmc_gym.agents.evaluate import ENV_IDS
from oasmc_gym.agents.train import load_sb3_policy

ROOT = Path(__file__).resolve().parent.parent


def _sha256(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def main() -> None:
    summary = json.loads((ROOT / "oasmc_gym/bench/policies/training_summary.json").read_text())
    for env_id in ENV_IDS:
        model_path = ROOT / "oasmc_gym/bench/policies" / f"{env_id}.zip"
        stats_path = ROOT / "oasmc_gym/bench/policies" / f"{env_id}_vecnormalize.pkl"
        policy = load_sb3_policy("ppo", env_id, model_path, stats_path)
        record = {
            "converted_from": {
                "model": str(model_path.relative_to(ROOT)),
                "model_sha256": _sha256(model_path),
                "vecnormalize": str(stats_path.relative_to(ROOT)),
                "vecnormalize_sha256": _sha256(stats_path),
                "by": "scripts/convert_shipped_ppo.py",
            },
            "summary": summary[env_id],
            "test_seeds": summary["test_seeds"],
        }
        stats = policy.obs_rms
        # The frozen statistics as PPOPolicy applies them (a VecNormalize-like view).
        vn = type("FrozenStats", (), {"norm_obs": stats is not None, "obs_rms": stats,
                                      "clip_obs": policy.clip_obs, "epsilon": policy.epsilon})()
        out = ROOT / "oasmc_gym/agents/shipped" / f"ppo-{env_id}.npz"
        export_sb3(policy.model, out, vecnormalize=vn, env_id=env_id, training=record)
        print(f"{model_path.name} -> {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
