"""scripts/robustness-table.py on evaluation files shaped like `concerto policy evaluate --json`:
the points lost against the nominal run of the same seed and scoring, and the bars verdict."""

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "robustness-table.py"
spec = importlib.util.spec_from_file_location("robustness_table", SCRIPT)
table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(table)


def write_run(out: Path, name: str, median: float, worst: float, nominal_cost: float,
              damage: int = 0, pid_cost: float = 0.07) -> None:
    summary = {"median_improvement_pct": median, "worst_improvement_pct": worst,
               "damage_events": damage, "peak_abs_error_deg": 12.5}
    (out / f"{name}.eval.json").write_text(json.dumps({"summary": summary, "benches": []}))
    bench = {"policy": {"avg_reward": nominal_cost}, "pid_1000hz": {"avg_reward": pid_cost}}
    (out / f"{name}.nominal.json").write_text(json.dumps({"summary": summary, "benches": [bench]}))


def test_points_lost_compare_like_with_like(tmp_path):
    write_run(tmp_path, "dr3-20hz-standard-s0", 91.0, 90.2, 0.0021)
    write_run(tmp_path, "nom-20hz-standard-s0", -150.0, -230.0, 0.0014)
    write_run(tmp_path, "dr3-20hz-standard-s0.avg50", 92.0, 90.6, 0.0016)
    write_run(tmp_path, "nom-20hz-standard-s0.avg50", -150.0, -230.0, 0.0011)
    rows = {(r["kind"], r["average"]): r for r in table.read_rows(tmp_path)}
    assert abs(rows[("dr3", 1)]["lost"] - 100 * (0.0021 - 0.0014) / 0.07) < 1e-9
    assert abs(rows[("dr3", 50)]["lost"] - 100 * (0.0016 - 0.0011) / 0.07) < 1e-9
    assert rows[("nom", 1)]["lost"] is None


def test_one_seed_under_the_bar_fails_the_condition(tmp_path, capsys):
    for seed, worst in [(0, 90.53), (1, 89.996), (2, 90.23)]:
        write_run(tmp_path, f"dr3-20hz-standard-s{seed}", 92.0, worst, 0.0016)
        write_run(tmp_path, f"nom-20hz-standard-s{seed}", -150.0, -230.0, 0.0011)
    for seed in range(3):
        write_run(tmp_path, f"dr3-40hz-standard-s{seed}", 96.0, 94.0, 0.0016)
        write_run(tmp_path, f"nom-40hz-standard-s{seed}", 70.0, 30.0, 0.0011)
    table.print_bars(table.read_rows(tmp_path))
    lines = {line.split(" | ")[2]: line for line in capsys.readouterr().out.splitlines() if "dr3" not in line and " | " in line}
    assert "89.996 %" in lines["20hz-standard"]
    assert "**not met**" in lines["20hz-standard"]
    assert lines["40hz-standard"].rstrip(" |").endswith("met")
    assert "not met" not in lines["40hz-standard"]


def test_figures_near_the_bar_never_print_on_its_other_side():
    assert table.pct(89.996) == "89.996 %"
    assert table.pct(90.004) == "90.00 %"
    assert table.pct(89.9999) == "89.9999 %"
    assert table.pct(-230.0) == "-230.00 %"


def test_damage_or_a_large_loss_fails_the_condition(tmp_path, capsys):
    write_run(tmp_path, "dr3-60hz-standard-s0", 91.0, 90.5, 0.0016, damage=1)
    write_run(tmp_path, "nom-60hz-standard-s0", 80.0, 75.0, 0.0011)
    write_run(tmp_path, "dr3-20hz-standard-s0", 92.0, 91.0, 0.0030)
    write_run(tmp_path, "nom-20hz-standard-s0", -150.0, -230.0, 0.0011)
    table.print_bars(table.read_rows(tmp_path))
    out = [line for line in capsys.readouterr().out.splitlines() if "standard" in line]
    assert len(out) == 2 and all("**not met**" in line for line in out)


def test_nominal_runs_from_another_matrix(tmp_path):
    rand, nom = tmp_path / "rand", tmp_path / "nom"
    rand.mkdir()
    nom.mkdir()
    write_run(rand, "dr3w-20hz-standard-s1.avg50", 92.1, 90.51, 0.0012)
    write_run(nom, "nom-20hz-standard-s1.avg50", -150.0, -230.0, 0.0011)
    write_run(nom, "dru-20hz-standard-s1.avg50", 91.0, 89.0, 0.0013)  # another matrix's randomised run
    assert table.read_rows(rand)[0]["lost"] is None
    rows = {r["kind"]: r for r in table.read_rows(rand, (nom,))}
    assert set(rows) == {"dr3w", "nom"}
    assert abs(rows["dr3w"]["lost"] - 100 * (0.0012 - 0.0011) / 0.07) < 1e-9
