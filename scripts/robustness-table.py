#!/usr/bin/env python3
"""The tables of docs/robustness.md from the outputs of scripts/robustness.sh or
scripts/robustness-matrix.sh.

    python3 scripts/robustness-table.py /tmp/robustness
    python3 scripts/robustness-table.py /tmp/rm3w --nominal /tmp/rm   # nominal runs from another OUT


One row per run and scoring (randomised `dr…` and nominal `nom`; the latest policy, and the mean of
its last N actors where `NAME.avgN.eval.json` exists): the improvement over the 1000 Hz PID on the
32 unseen imperfect benches (median, worst; two decimals, since the bar is 90 %), damage events and
peak |E| there, the nominal bench (`policy evaluate --benches 1`), the points lost there against the
nominal run of the same condition and seed scored the same way, and the run's best running average
(what Table 3 reports). Where the 1000 Hz PID alone damages some benches (60 Hz), the median and
worst are over the benches it survives, and the row says on how many. Evaluations that score the
wings' true angles too (`median_true_improvement_pct`) get a column with the same figures free of
the sensor noise.

A second table checks the robustness target (docs/robustness.md) per training kind and scoring, condition by condition: every
seed's median and worst bench ≥ 90 %, ≤ 2 points lost on the nominal bench, 0 damage events.

A randomised matrix run with NOMINAL=0 (scripts/robustness-matrix.sh) has no nominal runs of its own:
`--nominal DIR` takes them (the `nom-…` files only) from the OUT of an earlier matrix trained on the
same instruction set, since nominal runs do not depend on the randomised setting.
"""

import argparse
import json
from collections import defaultdict
from pathlib import Path

LABELS = {
    "dr": "randomised (8 workers)",
    "drf": "randomised + angle filter (8 workers)",
    "drw": "randomised, σ = 0.15 (8 workers)",
    "dri": "randomised, σ = 0.15, ¼ ideal (8 workers)",
    "dru": "randomised, σ = 0.15, ¼ ideal, 2 updates per transition (8 workers)",
    "drt": "randomised, σ = 0.15, ¼ ideal, 2 updates per transition, reward on the true angles (8 workers)",
    "dr3": "randomised, σ = 0.15, ¼ ideal, 3 updates per transition (8 workers)",
    "dr3w": "randomised, σ = 0.15, ¼ ideal, 3 updates per transition, wider networks (8 workers)",
    "nom": "nominal (1 worker)",
}
BAR_PCT = 90.0
BAR_LOST = 2.0


def load(p: Path):
    return json.loads(p.read_text()) if p.exists() else None


def nominal_pct(nom) -> float | None:
    """The policy's improvement over the 1000 Hz PID on the nominal bench."""
    if not nom:
        return None
    b = nom["benches"][0]
    pid = b["pid_1000hz"]["avg_reward"]
    return 100 * (1 - b["policy"]["avg_reward"] / pid) if pid else None


def read_rows(out: Path, nominal_dirs: tuple[Path, ...] = ()) -> list[dict]:
    """Every run of OUT, and the nominal (`nom-…`) runs of each of `nominal_dirs` that OUT lacks."""
    evals = sorted(out.glob("*.eval.json"))
    have = {ev.name for ev in evals}
    for d in nominal_dirs:
        evals += sorted(ev for ev in d.glob("nom-*.eval.json") if ev.name not in have)
        have |= {ev.name for ev in evals}
    rows = []
    for ev in evals:
        src = ev.parent
        name = ev.name[: -len(".eval.json")]
        stem, _, avg = name.partition(".avg")
        kind, rest = stem.split("-", 1)
        cond, seed = rest.rsplit("-s", 1)
        nom = load(src / f"{name}.nominal.json")
        train = load(src / f"{stem}.train.json")
        rows.append({
            "cond": cond, "kind": kind, "seed": int(seed), "average": int(avg) if avg else 1,
            "eval": load(ev)["summary"], "nominal": nom, "nominal_pct": nominal_pct(nom),
            "best": train["best_avg_reward"] if train else None,
        })
    by_key = {(r["cond"], r["kind"], r["seed"], r["average"]): r for r in rows}
    for r in rows:
        ref = by_key.get((r["cond"], "nom", r["seed"], r["average"]))
        lost = None
        if r["kind"] != "nom" and ref and ref["nominal_pct"] is not None and r["nominal_pct"] is not None:
            lost = ref["nominal_pct"] - r["nominal_pct"]
        r["lost"] = lost
    return rows


def pct(x: float) -> str:
    """Two decimals, or as many more as it takes for the printed figure to stay on x's side of the
    90 % bar (89.996 prints as 89.996, not 90.00)."""
    digits = 2
    while digits < 6 and (float(f"{x:.{digits}f}") >= BAR_PCT) != (x >= BAR_PCT):
        digits += 1
    return f"{x:.{digits}f} %"


def scoring(average: int) -> str:
    return "latest" if average == 1 else f"mean of last {average}"


def print_runs(rows: list[dict]) -> None:
    truth = any("median_true_improvement_pct" in r["eval"] for r in rows)
    extra = " true angles: median / worst |" if truth else ""
    print("| condition | training | policy | seed | unseen benches: median / worst vs PID 1000 |" + extra
          + " damage, peak \\|E\\| | nominal bench: policy vs PID 1000 | points lost vs nominal training | best running average (training benches) |")
    print("|---|---|---|---|---|" + ("---|" if truth else "") + "---|---|---|---|")
    for r in sorted(rows, key=lambda r: (r["cond"], r["kind"], r["average"], r["seed"])):
        e = r["eval"]
        nominal = "-"
        if r["nominal_pct"] is not None:
            nominal = f"{pct(r['nominal_pct'])} ({r['nominal']['benches'][0]['policy']['avg_reward']:.5f})"
        lost = f"{r['lost']:.2f}" if r["lost"] is not None else "-"
        best = f"{r['best']:.5f}" if r["best"] is not None else "-"
        unseen = f"{pct(e['median_improvement_pct'])} / {pct(e['worst_improvement_pct'])}"
        if e.get("pid_1000hz_damage_events"):
            unseen += f" (on {e['scored_benches']}; the PID alone damages {e['pid_1000hz_damage_events']})"
        if truth:
            m, w = e.get("median_true_improvement_pct"), e.get("worst_true_improvement_pct")
            unseen += " | " + (f"{pct(m)} / {pct(w)}" if m is not None and w is not None else "-")
        print(
            f"| {r['cond']} | {LABELS.get(r['kind'], r['kind'])} | {scoring(r['average'])} | {r['seed']} | {unseen} "
            f"| {e['damage_events']}, {e['peak_abs_error_deg']:.1f}° | {nominal} | {lost} | {best} |"
        )


def print_bars(rows: list[dict]) -> None:
    groups = defaultdict(list)
    for r in rows:
        if r["kind"] != "nom":
            groups[(r["kind"], r["average"], r["cond"])].append(r)
    if not groups:
        return
    print()
    print(f"| training | policy | condition | seeds | lowest median | lowest worst bench | most points lost | damage events | bars (≥ {BAR_PCT:.0f} %, ≤ {BAR_LOST:.0f} points, 0 damage) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (kind, average, cond), rs in sorted(groups.items()):
        med = min(r["eval"]["median_improvement_pct"] for r in rs)
        worst = min(r["eval"]["worst_improvement_pct"] for r in rs)
        losts = [r["lost"] for r in rs]
        lost = max(losts) if None not in losts else None
        damage = sum(r["eval"]["damage_events"] for r in rs)
        met = med >= BAR_PCT and worst >= BAR_PCT and damage == 0 and lost is not None and lost <= BAR_LOST
        verdict = "met" if met else ("no nominal run to compare" if lost is None and worst >= BAR_PCT else "**not met**")
        lost_s = f"{lost:.2f}" if lost is not None else "-"
        seeds = ", ".join(str(r["seed"]) for r in sorted(rs, key=lambda r: r["seed"]))
        print(f"| {LABELS.get(kind, kind)} | {scoring(average)} | {cond} | {seeds} | {pct(med)} | {pct(worst)} | {lost_s} | {damage} | {verdict} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", type=Path, default=Path("/tmp/robustness"))
    ap.add_argument("--nominal", type=Path, action="append", default=[], metavar="DIR",
                    help="take the nominal runs from this earlier OUT too (repeatable)")
    args = ap.parse_args()
    for d in [args.out, *args.nominal]:
        if not d.is_dir():
            ap.error(f"{d}: no such directory")
    rows = read_rows(args.out, tuple(args.nominal))
    print_runs(rows)
    print_bars(rows)


if __name__ == "__main__":
    main()
