"""A seeded mutator over whole solves: a damaged log (bytes flipped, cut, a stretch repeated
or dropped) ends in a solve (exit 0) or one clear line (exit 1), never a traceback. The
reader's own fuzz tests (tests/io/test_io_fuzz.py) go deeper into the format; this one checks
that what the reader lets through does not break the estimators or the outputs."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from rfgraph.cli import main

CASES = 24


@pytest.fixture(scope="module")
def clean_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("fuzz") / "clean.mcap"
    assert main(["simulate", "-o", str(path), "--duration", "20", "--seed", "4"]) == 0
    return path.read_bytes()


def _mutate(data: bytes, rng: random.Random) -> bytes:
    buf = bytearray(data)
    start = 64  # past the magic and header: damage inside the records, not just "not MCAP"
    how = rng.choice(["flip", "cut", "repeat", "drop"])
    if how == "flip":
        for _ in range(rng.randint(1, 40)):
            buf[rng.randrange(start, len(buf))] ^= 1 << rng.randrange(8)
    elif how == "cut":
        del buf[rng.randrange(start, len(buf)) :]
    else:
        a = rng.randrange(start, len(buf) - 1)
        b = min(len(buf), a + rng.randint(1, 4096))
        buf[a:b] = buf[a:b] * 2 if how == "repeat" else b""
    return bytes(buf)


@pytest.mark.parametrize("case", range(CASES))
def test_a_damaged_log_is_solved_or_refused_in_one_line(clean_log, tmp_path, capsys, case):
    rng = random.Random(1000 + case)
    log = tmp_path / "damaged.mcap"
    log.write_bytes(_mutate(clean_log, rng))
    args = ["solve", str(log), "-o", str(tmp_path / "out")] + (["--online"] if case % 2 else [])
    code = main(args)
    err = capsys.readouterr().err
    assert code in (0, 1)
    assert "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("rfgraph: error:")]
    assert len(errors) == (code == 1)
    if code == 0:
        assert (Path(tmp_path / "out") / "report.json").exists()
