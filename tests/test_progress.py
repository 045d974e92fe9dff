"""Progress that tells the truth (issue 19): "compiling…" before the first block, a rate and
ETA measured from the end of the first block (compilation excluded), a one-block run that says
it cannot move, and the acknowledgement of a first Ctrl-C. Driven by a fake clock and stream:
no timing on the real clock."""

from __future__ import annotations

import io
import signal

import pytest

from jaxsim.cli import guard
from jaxsim.engine.progress import Progress


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def bar(total, block=16, enabled=True):
    clock, stream = Clock(), io.StringIO()
    blocks = None if block is None else -(-total // block)
    return (Progress(total, enabled, block=block, blocks=blocks, stream=stream, clock=clock),
            clock, stream)


def last(stream: io.StringIO) -> str:
    return stream.getvalue().rsplit("\r", 1)[-1]


def test_compiling_is_said_before_the_first_block_and_the_rate_excludes_it():
    p, clock, stream = bar(64)
    assert stream.getvalue() == ("compiling… (the first block of 16 trials; the rate and ETA "
                                 "start when it ends)\n")
    clock.t += 5.0  # the first block: 5 s, mostly compiling
    p.update(16)
    line = last(stream)
    assert "16/64 trials" in line and "first block 5.0 s, compiling included" in line
    assert "ETA --" in line and "trials/s" not in line  # no rate from one block
    clock.t += 1.0  # the second block: 16 trials in 1 s
    p.update(16)
    line = last(stream)
    # 16 trials/s since the first block ended (with compilation it would be 32 / 6 s ≈ 5)
    assert "32/64 trials  16 trials/s  ETA 0:02" in line, line
    assert p.rate() == 16.0
    clock.t += 3.0  # a slow block: the rate is the mean since the first block's end
    p.update(32)
    assert p.rate() == 48 / 4.0 and "64/64 trials  12 trials/s  ETA 0:00" in last(stream)
    assert "#" * 30 in last(stream)
    p.close()
    assert stream.getvalue().endswith("\n")


def test_a_one_block_run_says_it_cannot_move_until_it_ends():
    p, clock, stream = bar(10, block=16)
    assert stream.getvalue() == ("compiling… then one block of 10 trials: no progress until "
                                 "it ends\n")
    clock.t += 2.0
    p.update(10)
    assert "10/10 trials" in last(stream)
    p, _, stream = bar(16, block=16)  # exactly one full block
    assert "one block of 16 trials" in stream.getvalue()
    p, _, stream = bar(17, block=16)
    assert "the first block of 16 trials" in stream.getvalue()


def test_without_a_block_size_and_when_disabled():
    p, clock, stream = bar(8, block=None)
    assert stream.getvalue().startswith("compiling… (the first block; ")
    p, clock, stream = bar(64, enabled=False)  # --quiet or not a terminal: nothing written
    clock.t += 5
    p.update(16)
    clock.t += 1
    p.update(16)
    p.close()
    assert stream.getvalue() == "" and p.rate() == 16.0 and p.done == 32
    p, _, stream = bar(0)  # nothing to run (a complete file resumed): nothing said
    p.close()
    assert stream.getvalue() == ""


def test_the_bar_stays_within_its_width_when_the_total_is_exceeded():
    p, clock, stream = bar(16, block=16)
    clock.t += 1
    p.update(32)  # an edge trace's total may be a bound that the trace revises
    line = last(stream)
    n = line.index("]") - 1  # the bar's width (fitted to the terminal: 80 columns here)
    assert 5 <= n <= 30 and line.startswith("[" + "#" * n + "]")


def test_the_acknowledgement_says_what_happens_and_how_to_stop_now():
    ack = guard.acknowledgement("sweep", progress=False)
    assert ack(signal.SIGINT) == ("jaxsim sweep: Ctrl-C heard: stopping after this block; "
                                  "press Ctrl-C again to stop now (the file stays valid)")
    assert ack(signal.SIGTERM).startswith("jaxsim sweep: SIGTERM heard: stopping after this "
                                          "block; send it again to stop now")
    assert "falsify: Ctrl-C heard: stopping after this generation;" in guard.acknowledgement(
        "falsify", False, "generation")(signal.SIGINT)
    # over a drawn bar, the line first clears the bar's line
    assert guard.acknowledgement("edge", progress=True)(signal.SIGINT).startswith(
        "\r\x1b[Kjaxsim edge: Ctrl-C heard")


@pytest.mark.slow
def test_a_sweep_tells_its_bar_how_many_blocks_it_runs(tmp_path, monkeypatch):
    """Blocks do not span the values of a choice-valued axis (each is its own program), so a
    small sweep over two of them is two blocks, not one; one over a numeric axis is one."""
    from jaxsim import cli
    from jaxsim.engine import sweep

    seen = []

    class Recorder(Progress):
        def __init__(self, total, enabled, **kw):
            super().__init__(total, False, **kw)
            seen.append((total, kw["block"], kw["blocks"]))

    monkeypatch.setattr(sweep, "Progress", Recorder)
    src = tmp_path / "s.toml"
    for grid, blocks in (('w_source = ["oracle", "differentiator"]', 2), ("L = [5, 10]", 1)):
        src.write_text(f'name = "s"\ntrials_per_cell = 3\n[params]\nduration = 0.05\n[grid]\n'
                       f'{grid}\n')
        assert cli.main(["sweep", str(src), "-o", str(tmp_path / f"{blocks}.h5"), "--quiet",
                         "--devices", "1", "--block", "16"]) == 0
        assert seen[-1] == (6, 16, blocks)


def test_the_start_line_names_the_output_after_the_checks(tmp_path, capsys):
    """Without --quiet a sweep says `writing OUT` (or `resuming OUT`) on stderr, once its
    file is laid out or checked: a refused --resume stays one line."""
    from jaxsim import cli

    src = tmp_path / "s.toml"
    src.write_text('name = "s"\ntrials_per_cell = 2\n[params]\nduration = 0.05\n[grid]\n'
                   'L = [5, 10]\n')
    out = tmp_path / "s.h5"
    capsys.readouterr()
    assert cli.main(["sweep", str(src), "-o", str(out), "--devices", "1"]) == 0
    assert capsys.readouterr().err.splitlines() == [f"writing {out}"]
    assert cli.main(["sweep", str(src), "-o", str(out), "--resume", "--set", "G=0.03"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "another study or other parameters" in err[0]
    assert cli.main(["sweep", str(src), "-o", str(out), "--resume", "--quiet"]) == 0
    assert capsys.readouterr().err == ""  # --quiet: not even the start line


def test_the_bar_fits_the_terminal_width(monkeypatch):
    """Every redraw fits in the terminal's columns less one (so that it never wraps): the
    bar narrows, then goes, then the counts are cut; 95 columns at most on a wide one."""
    for columns in (12, 20, 40, 60, 80, 200):
        monkeypatch.setenv("COLUMNS", str(columns))
        p, clock, stream = bar(10**6, block=16)
        for _ in range(3):
            clock.t += 7.5
            p.update(123_456)
        draws = [d.replace("\x1b[K", "") for d in stream.getvalue().split("\r")[1:]]
        assert len(draws) == 3
        assert all(len(d) <= columns - 1 for d in draws), (columns, draws)
        assert all("\n" not in d for d in draws)
        if columns == 200:  # the full bar: 30 columns, 37 % drawn
            assert draws[-1].startswith("[" + "#" * 11 + " " * 19 + "] 370368/1000000")
        if columns == 60:
            assert draws[-1].startswith("[") and "370368/1000000 trials" in draws[-1]
    monkeypatch.delenv("COLUMNS")
    from jaxsim.engine import progress

    assert progress.width(io.StringIO()) == 80  # not a terminal: 80
