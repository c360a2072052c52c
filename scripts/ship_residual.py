"""Ship the median seed of a ten-seed residual run, and write every quoted figure from files.

    python scripts/ship_residual.py RUN_DIR        (RUN_DIR: the output of delta4 train --seeds)

1. Picks the median seed on the circle's tracking RMSE (``RUN_DIR/report.json``), copies its
   ``final_model.zip`` to ``agents/data/residual_ssmc.zip`` and its metadata, with
   ``eval_paper_circle`` (the shipped model and SSMC scored by ``delta4 evaluate --json`` on
   the default backend and on the analytic one), ``report`` (the ten-seed figures) and
   ``reproduction`` (the short command of ``tests/test_residual.py`` and the figure it
   wrote here), to ``agents/data/residual_ssmc.json``.
2. Copies the report (``docs/residual-seeds.md``, ``docs/residual_learning_curves.png``).
3. Rewrites the generated blocks of ``README.md`` and ``docs/residual-rl.md`` (between
   ``<!-- figures:residual -->`` and ``<!-- /figures:residual -->``) from those files: no figure
   in them is typed by hand.

``python scripts/ship_residual.py --figures-only`` does step 3 alone from the shipped files.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from agents.training import read_csv

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "agents" / "data"
MODEL, META = DATA / "residual_ssmc.zip", DATA / "residual_ssmc.json"
BEGIN, END = "<!-- figures:residual -->", "<!-- /figures:residual -->"
#: The short version of the documented command (tests/test_residual.py runs it).
SHORT = [
    "train", "--backend", "analytic", "--eval-backend", "analytic", "--n-envs", "16",
    "--steps", "3000", "--eval-freq", "3000", "--checkpoint-freq", "0", "--no-progress",
]  # fmt: skip


def delta4(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "delta4_env.cli.main", *args],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode:
        raise SystemExit(f"delta4 {' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout


def mean(values: list[float]) -> float:
    return sum(values) / len(values)


def scored(controller: str, backend: str, trajectory: str = "circle") -> dict[str, float]:
    d = json.loads(delta4("evaluate", "--controller", controller, "--backend", backend,
                          "--trajectory", trajectory, "--json"))  # fmt: skip
    return {
        "tracking_rmse_deg": round(mean(d["tracking_rmse_deg"]), 6),
        "sync_rmse_deg": round(mean(d["sync_rmse_deg"]), 6),
        "peak_torque_nm": d["peak_torque_nm"],
        "authority": d["authority"],
    }


def short_run(seed: int) -> dict[str, float]:
    """The short command's last evaluation (what tests/test_residual.py compares)."""
    with tempfile.TemporaryDirectory() as tmp:
        delta4(*SHORT, "--seed", str(seed), "--out", f"{tmp}/run")
        last = read_csv(Path(tmp) / "run" / "eval.csv")[-1]
    return {k: last[k] for k in ("tracking_rmse_deg", "sync_rmse_deg")}


def ship(run: Path) -> None:
    report = json.loads((run / "report.json").read_text())
    seed = int(report["trajectories"]["circle"]["tracking_rmse_deg"]["median_seed"])
    src = run / f"seed_{seed}"
    shutil.copyfile(src / "final_model.zip", MODEL)
    meta = json.loads((src / "final_model.json").read_text())
    META.write_text(json.dumps(meta, indent=2) + "\n")  # the model's own metadata, before scoring
    meta["script"] = "scripts/train_residual.sh"
    meta["shipped_as"] = f"median seed of {len(report['seeds'])} ({run.name}/report.json)"
    meta["eval_paper_circle"] = {
        backend: {"residual": scored("residual", backend), "ssmc": scored("ssmc", backend)}
        for backend in ("pybullet", "analytic")
    }
    meta["report"] = {
        "seeds": report["seeds"],
        "trajectories": report["trajectories"],
        "overall": report["overall"],
        "time_to_goal_s": report["time_to_goal_s"],
    }
    meta["reproduction"] = {"command": "delta4 " + " ".join(SHORT) + f" --seed {seed}",
                            "seed": seed, **short_run(seed)}  # fmt: skip
    META.write_text(json.dumps(meta, indent=2) + "\n")
    shutil.copyfile(run / "report.md", ROOT / "docs" / "residual-seeds.md")
    if (run / "learning_curves.png").exists():
        shutil.copyfile(run / "learning_curves.png", ROOT / "docs" / "residual_learning_curves.png")
    print(f"shipped seed {seed} of {run} -> {MODEL}")


def block(meta: dict) -> str:
    """The generated Markdown block: the shipped model and SSMC, the ten-seed IQM."""
    ev = meta["eval_paper_circle"]["pybullet"]
    res, ssmc = ev["residual"], ev["ssmc"]
    auth = res["authority"]
    shipped_as = meta.get("shipped_as", "seed " + str(meta["seed"]))
    lines = [
        BEGIN,
        f"Shipped model (`agents/data/residual_ssmc.zip`, {shipped_as}), "
        f"paper circle, PyBullet, `paper-rig`, episode seed 0, authority {auth['name']} "
        f"({auth['torque_nm']} N·m): tracking / sync RMSE **{res['tracking_rmse_deg']:.4f} / "
        f"{res['sync_rmse_deg']:.4f} deg** against SSMC's {ssmc['tracking_rmse_deg']:.4f} / "
        f"{ssmc['sync_rmse_deg']:.4f} deg; peak command {res['peak_torque_nm']} N·m.",
        "",
    ]
    rep = meta.get("report")
    if rep:
        lines += [
            f"Over {len(rep['seeds'])} seeds (IQM, 95 % stratified-bootstrap CI, analytic "
            "backend; `docs/residual-seeds.md`):",
            "",
            "| trajectory | SSMC tracking | IQM tracking [CI] | SSMC sync | IQM sync [CI] |",
            "| --- | --- | --- | --- | --- |",
        ]
        for name, row in rep["trajectories"].items():
            t, s = row["tracking_rmse_deg"], row["sync_rmse_deg"]
            if "iqm" not in t or "iqm" not in s:
                lines.append(f"| {name} | {t['ssmc']:.4f} | failed | {s['ssmc']:.4f} | failed |")
                continue
            lines.append(
                f"| {name} | {t['ssmc']:.4f} | {t['iqm']:.4f} [{t['ci95'][0]:.4f}, "
                f"{t['ci95'][1]:.4f}] | {s['ssmc']:.4f} | {s['iqm']:.4f} [{s['ci95'][0]:.4f}, "
                f"{s['ci95'][1]:.4f}] |"
            )
    lines.append(END)
    return "\n".join(lines)


def write_figures() -> None:
    meta = json.loads(META.read_text())
    text = block(meta)
    for path in (ROOT / "README.md", ROOT / "docs" / "residual-rl.md"):
        doc = path.read_text()
        if BEGIN not in doc:
            raise SystemExit(f"{path}: no {BEGIN} block to rewrite")
        head, rest = doc.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        path.write_text(head + text + tail)
        print(f"rewrote the figures of {path.relative_to(ROOT)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", type=Path, help="RUN_DIR of delta4 train --seeds")
    parser.add_argument("--figures-only", action="store_true")
    args = parser.parse_args()
    if not args.figures_only:
        if args.run is None:
            parser.error("give RUN_DIR (or --figures-only)")
        ship(args.run)
    write_figures()


if __name__ == "__main__":
    main()
