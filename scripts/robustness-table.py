#!/usr/bin/env python3
"""The tables of docs/robustness.md from the outputs of scripts/robustness.sh.

    python3 scripts/robustness-table.py /tmp/robustness

One row per run (randomised `dr` and nominal `nom`): the improvement over the 1000 Hz PID on the
32 unseen imperfect benches (median, worst), damage events and peak |E| there, and on the nominal
bench (the deterministic latest policy, `policy evaluate --benches 1`), with the run's best running
average (what Table 3 reports) and its improvement over the nominal PID. Where the 1000 Hz PID
alone damages some benches (60 Hz), the median and worst are over the benches it survives, and the
row says on how many. Evaluations that score the wings' true angles too (`median_true_improvement_pct`)
get a column with the same figures free of the sensor noise.
"""

import json
import sys
from pathlib import Path

LABELS = {
    "dr": "randomised (8 workers)",
    "drf": "randomised + angle filter (8 workers)",
    "drw": "randomised, σ = 0.15 (8 workers)",
    "dri": "randomised, σ = 0.15, ¼ ideal (8 workers)",
    "dru": "randomised, σ = 0.15, ¼ ideal, 2 updates per transition (8 workers)",
    "drt": "randomised, σ = 0.15, ¼ ideal, 2 updates per transition, reward on the true angles (8 workers)",
    "nom": "nominal (1 worker)",
}
PID_NOMINAL = {}  # condition -> 1000 Hz PID cost on the ideal bench (from the nominal evaluations)


def load(p: Path):
    return json.loads(p.read_text()) if p.exists() else None


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/robustness")
    rows = []
    for ev in sorted(out.glob("*.eval.json")):
        name = ev.name[: -len(".eval.json")]
        kind, rest = name.split("-", 1)
        cond, seed = rest.rsplit("-s", 1)
        e = load(ev)["summary"]
        nom = load(out / f"{name}.nominal.json")
        train = load(out / f"{name}.train.json")
        nb = nom["benches"][0] if nom else None
        pid = nb["pid_1000hz"]["avg_reward"] if nb else None
        best = train["best_avg_reward"] if train else None
        rows.append((cond, kind, int(seed), e, nb, pid, best))
    truth = any("median_true_improvement_pct" in r[3] for r in rows)
    extra = " true angles: median / worst |" if truth else ""
    print("| condition | training | seed | unseen benches: median / worst vs PID 1000 |" + extra + " damage, peak \\|E\\| | nominal bench: policy vs PID 1000 | best running average (training benches) |")
    print("|---|---|---|---|" + ("---|" if truth else "") + "---|---|---|")
    for cond, kind, seed, e, nb, pid, best in sorted(rows, key=lambda r: (r[0], r[1], r[2])):
        nominal = "-"
        if nb and pid:
            nominal = f"{100 * (1 - nb['policy']['avg_reward'] / pid):.1f} % ({nb['policy']['avg_reward']:.5f})"
        best_s = f"{best:.5f}" if best is not None else "-"
        label = LABELS.get(kind, kind)
        unseen = f"{e['median_improvement_pct']:.1f} % / {e['worst_improvement_pct']:.1f} %"
        if e.get("pid_1000hz_damage_events"):
            unseen += f" (on {e['scored_benches']}; the PID alone damages {e['pid_1000hz_damage_events']})"
        if truth:
            m, w = e.get("median_true_improvement_pct"), e.get("worst_true_improvement_pct")
            unseen += " | " + (f"{m:.1f} % / {w:.1f} %" if m is not None and w is not None else "-")
        print(
            f"| {cond} | {label} | {seed} | {unseen} "
            f"| {e['damage_events']}, {e['peak_abs_error_deg']:.1f}° | {nominal} | {best_s} |"
        )


if __name__ == "__main__":
    main()
