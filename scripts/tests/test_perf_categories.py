"""scripts/perf-categories.py on `perf report --no-children --sort symbol --stdio` lines: every
symbol lands in the first category it matches, the rest in "everything else", and input with no
symbol lines is refused."""

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "perf-categories.py"

REPORT = """# Samples: 32K of event 'cpu-clock:ppp'
#
    39.59%  [.] gemm_f32::microkernel::avx512f::f32::x4x6   -      -
     8.34%  [.] __memmove_avx512_unaligned_erms              -      -
     6.19%  [.] __expm1f                                     -      -
     2.89%  [.] concerto_sac::optim::FlatOptimizer::step     -      -
     2.60%  [.] concerto_sac::update::step                   -      -
     1.50%  [k] clear_page_erms                              -      -
     0.45%  [.] std::thread::local::LocalKey<T>::with        -      -
"""


def run(stdin: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], input=stdin,
                          capture_output=True, text=True)


def category(out: str, name: str) -> float:
    line = next(l for l in out.splitlines() if l.strip().endswith(name))
    return float(line.split("%")[0])


def test_symbols_sum_by_category():
    r = run(REPORT, "--rest", "1")
    assert r.returncode == 0, r.stderr
    assert category(r.stdout, "gemm microkernels") == 39.6
    assert category(r.stdout, "memmove / memset") == 8.3
    assert category(r.stdout, "libm of the host head (tanh, exp, log)") == 6.2
    # The optimiser is matched before the catch-all of the update's own code.
    assert category(r.stdout, "optimiser (flat Adam / Lion)") == 2.9
    assert category(r.stdout, "host code of the update (head, losses, stacking, replay, rng)") == 2.6
    assert category(r.stdout, "kernel page clearing (page faults)") == 1.5
    assert "0.45 %  std::thread::local::LocalKey<T>::with" in r.stdout
    assert "61.6 %  listed (7 symbols)" in r.stdout


def test_no_symbol_lines_is_an_error():
    r = run("# only a header\n")
    assert r.returncode == 2
    assert "no `perf report --stdio` symbol lines" in r.stderr
