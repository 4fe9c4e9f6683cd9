"""A few hundred seeded fuzz cases (tests/fuzz/fuzz_tasks.py) through the real CLI entry.

Every case must answer with exit 0, 1 or 2 (or, for a valid task's `run`, begin the run), and
print no traceback and no internal error. Time is not asserted here (a loaded machine);
`python tests/fuzz/fuzz_tasks.py --cases 10000` prints the timings.
"""

from __future__ import annotations

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("fuzz_tasks", HERE / "fuzz" / "fuzz_tasks.py")
fuzz = importlib.util.module_from_spec(_spec)
sys.modules["fuzz_tasks"] = fuzz
_spec.loader.exec_module(fuzz)

CASES = 200
SEED = 20261216


@pytest.fixture(scope="module")
def work():
    d = fuzz.workdir()
    fuzz.warm_up(d, [t for t in fuzz.TASKS if t.name == "v_block.yaml"])
    yield d
    shutil.rmtree(d, ignore_errors=True)


def test_cases_are_reproducible():
    a, b = fuzz.make_case(17, SEED), fuzz.make_case(17, SEED)
    assert a == b and fuzz.make_case(18, SEED) != a


def test_fuzz_in_process(work):
    outcomes = [fuzz.run_case(fuzz.make_case(i, SEED), work, limit=30.0) for i in range(CASES)]
    bad = [o for o in outcomes if not o.ok]
    assert not bad, [(o.index, o.code, o.detail, " ".join(o.argv)) for o in bad[:5]]
    codes = {o.code for o in outcomes}
    assert {0, 2} <= codes  # the mutations reach both valid tasks and invalid ones


def test_fuzz_subprocess(work):
    """Eight mutated files in one fresh `python -m actsense.engine.cli.main validate` process."""
    import subprocess

    paths = []
    for i in range(8):
        p = work / "t" / f"sub{i}.yaml"
        p.write_text(fuzz.make_case(1000 + i, SEED).text, encoding="utf-8", errors="surrogatepass")
        paths.append(str(p))
    proc = subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", "validate", *paths],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=work,
    )
    text = proc.stdout + proc.stderr
    assert proc.returncode in (0, 1, 2) and "Traceback" not in text and "internal error" not in text, text[-2000:]
    assert sum(p in text for p in paths) == 8  # every file answered


@pytest.mark.parametrize("special", ["alias_bomb", "deep_flow", "huge", "python_tag", "bomb_in_task"])
def test_special_inputs(work, special):
    text = (fuzz.ROOT / "tasks" / "table2" / "v_block.yaml").read_text()
    case = fuzz.Case(0, "table2/v_block.yaml", [special], fuzz.SPECIAL[special](text), "validate")
    o = fuzz.run_case(case, work, limit=30.0)
    assert o.ok and o.code == 2, (o.code, o.detail)  # an invalid task


@pytest.mark.parametrize(
    "override, words",
    [
        ("subtasks={}", "no subtasks"),  # once a StopIteration in the builder
        ("spaces.C.x=[-1e308, 1e308]", "beyond 10^18 cells"),  # once an OverflowError in the particle check
        ("spaces.C.x=[0.45, .nan]", "finite number"),  # NaN and inf reach no field
        ("probe.radius=.inf", "finite number"),
    ],
)
def test_found_by_the_fuzzer(override, words, capsys):
    from actsense.engine.cli.main import main

    code = main(["validate", str(fuzz.ROOT / "tasks" / "table3" / "v_block_random.yaml"), "--set", override])
    out = capsys.readouterr()
    assert code in (0, 2) and words in out.out and "internal error" not in out.err
