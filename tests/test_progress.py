"""Progress reports (voke.progress): a bar on a terminal, a few whole lines elsewhere."""

from __future__ import annotations

import io
import re

from tqdm import tqdm

from voke.cli import main
from voke.progress import LineProgress, progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_pipe_gets_one_line_per_tenth_and_a_final_one():
    log = io.StringIO()
    items = list(progress_bar(range(1000), desc="render", unit="frame", file=log))
    assert items == list(range(1000))
    lines = log.getvalue().splitlines()
    assert len(lines) == 10 and "\r" not in log.getvalue()
    assert lines[0].startswith("render: 100 of 1000 frame (10 %), ")
    assert lines[-1].startswith("render: 1000 of 1000 frame (100 %), ")


def test_update_and_postfix_without_an_iterable():
    log = io.StringIO()
    with progress_bar(total=3, desc="epoch 1/5", unit="batch", file=log) as bar:
        assert isinstance(bar, LineProgress)
        for _ in range(3):
            bar.update(1)
        bar.set_postfix(loss="0.0123")
    lines = log.getvalue().splitlines()
    assert len(lines) == 3  # a step per item for 3 items: lines at 1 and 2, then the final one
    assert re.fullmatch(r"epoch 1/5: 3 of 3 batch \(100 %\), [\d.]+ s, loss=0\.0123", lines[-1])


def test_a_terminal_gets_a_tqdm_bar_and_disable_prints_nothing():
    bar = progress_bar(range(5), desc="x", file=_Terminal())
    assert isinstance(bar, tqdm)
    bar.close()
    quiet = io.StringIO()
    assert list(progress_bar(range(5), disable=True, file=quiet)) == list(range(5))
    assert quiet.getvalue() == ""


def test_a_piped_dataset_validate_writes_a_few_lines(sim_dataset, capsys):
    assert main(["dataset", "validate", str(sim_dataset)]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    progress_lines = [line for line in err.splitlines() if line.startswith("validate: ")]
    assert len(progress_lines) == 10 and progress_lines[-1].startswith("validate: 240 of 240")
