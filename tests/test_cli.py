"""What the commands share: size checks (sizing), output folders (folder), progress, help, statuses."""

from __future__ import annotations

import argparse
import io
import time

import pytest

from jaxuam.config import MAX_SEED
from jaxuam.runtime import cli, sizing
from jaxuam.runtime import folder as runfolder


def test_check_fits_refuses_memory_and_time_it_cannot_afford(monkeypatch):
    monkeypatch.setattr(sizing, "available_memory_bytes", lambda: 10 * 2**30)
    sizing.check_fits("a run", 7 * 2**30, 3600.0, accept_long=False)
    with pytest.raises(sizing.TooLargeError, match=r"needs about 9.0 GiB .* 10.0 GiB is available"):
        sizing.check_fits("a run", 9 * 2**30, 1.0, accept_long=False)
    with pytest.raises(sizing.TooLargeError, match=r"about 3.0 days .* --accept-long-run"):
        sizing.check_fits("a run", 1.0, 3 * 86400.0, accept_long=False)
    sizing.check_fits("a run", 1.0, 3 * 86400.0, accept_long=True)  # accepted knowingly
    with pytest.raises(sizing.TooLargeError, match="needs about"):  # memory is never waived
        sizing.check_fits("a run", 20 * 2**30, 1.0, accept_long=True)


def test_seed_range():
    cli.check_seed(0)
    cli.check_seed(MAX_SEED)
    for bad in (-1, MAX_SEED + 1, 2**70):
        with pytest.raises(cli.InputError, match="--seed must be in"):
            cli.check_seed(bad)
    with pytest.raises(cli.InputError, match=f"\\[0, {MAX_SEED - 3}\\]"):
        cli.check_seed(MAX_SEED, lanes=4)


def test_output_folder_holds_one_run(tmp_path):
    folder = runfolder.OutputFolder(tmp_path / "out", ("a.csv", "b.json"))
    assert folder.kept() == f"nothing was written to {tmp_path / 'out'}"
    folder.claim()
    assert (tmp_path / "out" / runfolder.INCOMPLETE).exists()
    (tmp_path / "out" / "a.csv").write_text("1")
    (tmp_path / "out" / "notes.txt").write_text("the user's own file")
    assert "a.csv" in folder.kept() and runfolder.INCOMPLETE in folder.kept()
    folder.finish()
    assert not (tmp_path / "out" / runfolder.INCOMPLETE).exists()
    again = runfolder.OutputFolder(tmp_path / "out", ("a.csv", "b.json"))
    with pytest.raises(runfolder.FolderError, match=r"already holds a run \(a.csv\); pass --overwrite"):
        again.claim()
    again.claim(overwrite=True)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [runfolder.INCOMPLETE, "notes.txt"]
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(runfolder.FolderError, match="cannot write to output folder"):
        runfolder.OutputFolder(blocker / "sub", ()).claim()


class _Pipe(io.StringIO):
    def isatty(self) -> bool:
        return False


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_pipe_is_plain_lines_every_few_seconds(monkeypatch):
    clock = iter([0.0, 0.0, 0.0, 1.0, 2.0, 6.0])  # start, phase, one per update
    monkeypatch.setattr(cli.time, "perf_counter", lambda: next(clock))
    pipe = _Pipe()
    bar = cli.Progress(True, every_s=5.0, stream=pipe, heartbeat_s=0)
    bar.phase("flying")
    for done in (1, 2, 3, 4):
        bar.update(done, 10, f"step {done}")
    bar.close()
    lines = pipe.getvalue().splitlines()
    assert "\r" not in pipe.getvalue()
    assert lines[0] == "flying  0 s elapsed"  # the phase is shown at once
    assert [line.split(":")[1].split()[1] for line in lines[1:]] == ["1", "4"]  # t = 0 s and 6 s
    assert all(line.startswith("flying: step") and "left" in line for line in lines[1:])


def test_a_quiet_progress_line_is_shown_again_by_the_heartbeat():
    pipe = _Pipe()
    bar = cli.Progress(True, every_s=5.0, stream=pipe, heartbeat_s=0.05)
    bar.phase("compiling")
    bar.update(1, 3, "program 1/3")
    time.sleep(2.5)  # the heartbeat looks once a second at most
    bar.close()
    lines = pipe.getvalue().splitlines()
    assert lines[:2] == ["compiling  0 s elapsed", "compiling: program 1/3  0 s elapsed  0 s left"]
    again = lines[2:]
    assert again and all(line.startswith("compiling: program 1/3  ") for line in again)
    assert all(line.endswith(" s elapsed") for line in again)  # no stale "left" on a heartbeat
    n = len(pipe.getvalue())
    time.sleep(1.2)
    assert len(pipe.getvalue()) == n  # closed: no more lines


def test_progress_on_a_terminal_redraws_one_line():
    term = _Terminal()
    bar = cli.Progress(True, stream=term)
    bar.phase("training")
    for done in range(5):
        bar.update(done, 5, f"chunk {done}")
    bar.close()
    assert term.getvalue().count("\r") == 6 and term.getvalue().endswith("\n")
    assert term.getvalue().count("\n") == 1


def _screen(text: str) -> str:
    """What a terminal shows of ``text``: carriage return, erase to end of line, one line."""
    line, col = [], 0
    for part in text.replace(cli.ERASE_TO_END, "\x00").split("\r"):
        col = 0
        for i, segment in enumerate(part.split("\x00")):
            if i > 0:
                del line[col:]
            line[col:col + len(segment)] = segment
            col += len(segment)
    return "".join(line)


def test_a_shorter_progress_line_leaves_no_residue():
    term = _Terminal()
    bar = cli.Progress(True, stream=term)
    bar.phase("sweep")
    bar.update(1, 1000, "slice 1, " + "x" * 150)
    bar.update(999, 1000, "done")
    assert _screen(term.getvalue()).rstrip().endswith("elapsed  0 s left")
    assert "lefttt" not in _screen(term.getvalue()) and "x" not in _screen(term.getvalue())


def test_overwrite_clears_sub_folders_and_an_interrupted_claim_puts_the_folder_back(tmp_path):
    names = ("a.csv", "last/p.json")
    out = tmp_path / "out"
    first = runfolder.OutputFolder(out, names)
    first.claim()
    (out / "a.csv").write_text("1")
    (out / "last").mkdir()
    (out / "last" / "p.json").write_text("{}")
    first.finish()
    again = runfolder.OutputFolder(out, names)
    with pytest.raises(runfolder.FolderError, match=r"already holds a run \(a.csv, last/p.json\)"):
        again.claim()
    again.claim(overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == [runfolder.INCOMPLETE]  # last/ is gone too
    # Interrupted before it wrote anything: the marker goes, and the message says so.
    assert again.interrupted() == (f"nothing was written to {out} (--overwrite had removed the run "
                                   "it held)")
    assert out.is_dir() and not any(out.iterdir())
    # A folder the claim made is removed again; one that holds a file is described.
    fresh = runfolder.OutputFolder(tmp_path / "new", names)
    fresh.claim()
    assert fresh.interrupted() == f"nothing was written to {tmp_path / 'new'}"
    assert not (tmp_path / "new").exists()
    half = runfolder.OutputFolder(tmp_path / "half", names)
    half.claim()
    (tmp_path / "half" / "a.csv").write_text("1")
    assert half.interrupted() == (f"{tmp_path / 'half'} is marked {runfolder.INCOMPLETE} and "
                                  "holds a.csv; pass --overwrite to replace it")
    assert (tmp_path / "half" / runfolder.INCOMPLETE).exists()


def test_help_shows_each_default_once():
    p = argparse.ArgumentParser(formatter_class=cli.HelpFormatter)
    p.add_argument("--a", default=3, help="a number")
    p.add_argument("--b", default=None, help="b (default: computed)")
    p.add_argument("--c", action="store_true", help="a flag")
    text = p.format_help()
    assert "(default: 3)" in text and "(default: None)" not in text
    assert text.count("default:") == 2 and "(default: False)" not in text


def test_main_wrapper_turns_input_errors_and_interrupts_into_statuses(capsys):
    def bad():
        raise cli.InputError("no such thing")

    def stopped():
        raise KeyboardInterrupt

    assert cli.main_wrapper("tool", bad) == 2
    assert capsys.readouterr().err.strip() == "tool: error: no such thing"
    assert cli.main_wrapper("tool", stopped, lambda: "kept x") == 130
    assert capsys.readouterr().err.strip() == "tool: interrupted; kept x"


@pytest.mark.parametrize("error", [runfolder.FolderError, sizing.TooLargeError])
def test_main_wrapper_turns_the_librarys_input_errors_into_one_line(capsys, error):
    def refused():
        raise error("cannot use this")

    assert cli.main_wrapper("tool", refused) == 2
    assert capsys.readouterr().err.strip() == "tool: error: cannot use this"


def test_a_bug_is_not_dressed_as_bad_input():
    def bug():
        raise ValueError("an internal mistake")

    with pytest.raises(ValueError, match="internal mistake"):
        cli.main_wrapper("tool", bug)


@pytest.mark.parametrize("command, flags", [
    ("sweep", ["--out", "--policy", "--map"]),
    ("replay", ["--out", "--sweep", "--policy", "--map"]),
])
def test_an_empty_path_flag_is_refused_by_every_command(capsys, command, flags):
    from jaxuam import replay
    from jaxuam.sweep import cli as sweep_cli

    parser = sweep_cli.parser() if command == "sweep" else replay.parser()
    for flag in flags:
        with pytest.raises(SystemExit) as exit_info:
            parser.parse_args([flag, " "])
        assert exit_info.value.code == 2
        assert f"argument {flag}: expected a path" in capsys.readouterr().err
