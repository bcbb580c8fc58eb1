"""The progress output (protocol/progress.py): in place on a terminal, tqdm-like lines otherwise;
and the command-line counts that must be positive."""

from __future__ import annotations

import io

import pytest

from taichi_dem import cli
from taichi_dem.protocol import progress as progress_mod
from taichi_dem.protocol.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_not_a_terminal_prints_lines_per_event_and_per_few_percent(tmp_path, monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(progress_mod.time, "perf_counter", lambda: clock[0])
    out = io.StringIO()
    p = Progress(tmp_path / "log.txt", quiet=False, stream=out)
    for k in range(101):  # one status per percent, ten per second
        clock[0] = k / 10
        p.line(f"status {k}", fraction=k / 100)
    p.event("load step 1 equilibrated")
    for k in range(3):  # statuses without a fraction: at most one per NON_TTY_INTERVAL_S
        clock[0] = 100 + k * progress_mod.NON_TTY_INTERVAL_S / 2
        p.line(f"plain {k}")
    p.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    every = round(progress_mod.NON_TTY_STEP * 100)
    assert lines[:-3] == [f"status {k}" for k in range(0, 101, every)]
    assert lines[-3:] == ["load step 1 equilibrated", "plain 0", "plain 2"]
    log = (tmp_path / "log.txt").read_text()
    assert log.count("\n") == 1 and log.endswith("load step 1 equilibrated\n")


def test_terminal_redraws_in_place_once_a_second(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(progress_mod.time, "perf_counter", lambda: clock[0])
    out = Terminal()
    p = Progress(None, quiet=False, stream=out)
    for k in range(25):
        clock[0] = k * 0.25
        p.line(f"s{k}", fraction=k / 25)
    p.event("done")
    text = out.getvalue()
    assert [t.strip() for t in text.split("\r") if t.strip()] == ["s0", "s4", "s8", "s12", "s16",
                                                                  "s20", "s24", "done"]
    assert text.endswith("\n") and text.count("\n") == 1
    quiet = Terminal()
    q = Progress(None, quiet=True, stream=quiet)
    q.line("x", force=True)
    q.event("y")
    assert quiet.getvalue() == ""


@pytest.mark.parametrize("argv, needle", [
    (["bench", "--steps", "-5"], "--steps: -5 is not allowed: must be >= 1"),
    (["bench", "--steps", "0"], "--steps: 0 is not allowed"),
    (["bench", "--n", "1"], "--n: 1 is not allowed: must be >= 2"),
    (["bench", "--relax", "-1"], "--relax: -1 is not allowed: must be >= 0"),
    (["bench", "--threads", "0"], "--threads: 0 is not allowed"),
    (["bench", "--steps", "many"], "'many' is not an integer"),
    (["run", "x.toml", "--out", "o", "--threads", "0"], "--threads: 0 is not allowed"),
    (["sweep", "s.toml", "--out", "o", "--retries", "-1"], "--retries: -1 is not allowed"),
])
def test_non_positive_counts_refused(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err


@pytest.mark.parametrize("command", [[], ["run"], ["bench"], ["sweep"], ["ensemble"], ["study"]])
def test_help_renders(command, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([*command, "--help"])
    assert exc.value.code == 0 and "usage: taichi-dem" in capsys.readouterr().out
