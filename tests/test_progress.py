"""Progress reports: tqdm bars only on a terminal; plain lines, without carriage returns, in logs."""

import io

from actionbind import progress
from test_cli import run


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_plain_lines_off_a_terminal():
    out = io.StringIO()
    bar = progress.progress_bar(total=10, desc="collect", unit=" episodes", file=out, interval=0.0)
    assert isinstance(bar, progress.PlainProgress)
    for i in range(10):
        bar.set_postfix(attempts=2 * (i + 1))
        bar.update(1)
    bar.close()
    text = out.getvalue()
    assert "\r" not in text and text.count("\n") == 11        # one line an update at interval 0, one at the end
    assert text.splitlines()[-1].startswith("collect: 10/10 episodes (100%)") and "attempts=20" in text


def test_a_line_at_the_start_then_a_minute_by_default_and_none_when_disabled():
    out = io.StringIO()
    bar = progress.progress_bar(total=1000, desc="train", file=out)
    for _ in range(1000):
        bar.update(1)
    bar.close()
    assert out.getvalue().count("\n") == 2                    # the first update's line and the closing one
    quiet = io.StringIO()
    with progress.progress_bar(total=5, file=quiet, disable=True) as b:
        b.update(5)
    assert quiet.getvalue() == ""


def test_a_terminal_gets_a_tqdm_bar():
    from tqdm import tqdm

    bar = progress.progress_bar(total=3, file=Tty())
    assert isinstance(bar, tqdm)
    bar.close()
    assert list(progress.progress_iter([1, 2, 3], file=io.StringIO())) == [1, 2, 3]


def test_a_piped_command_writes_no_carriage_returns(tmp_path):
    p = run("collect", "shapes-eval", "--episodes", "20", "--out", "e.h5", cwd=tmp_path)
    assert "\r" not in p.stderr and "\r" not in p.stdout
