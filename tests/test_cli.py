"""The CLI layer shared by train.py and sweep_capacity.py: size checks, folders, progress, help."""

from __future__ import annotations

import argparse
import io

import pytest

from jaxuam.runtime import cli


def test_check_fits_refuses_memory_and_time_it_cannot_afford(monkeypatch):
    monkeypatch.setattr(cli, "available_memory_bytes", lambda: 10 * 2**30)
    cli.check_fits("a run", 7 * 2**30, 3600.0, accept_long=False)
    with pytest.raises(cli.InputError, match=r"needs about 9.0 GiB .* 10.0 GiB is available"):
        cli.check_fits("a run", 9 * 2**30, 1.0, accept_long=False)
    with pytest.raises(cli.InputError, match=r"about 3.0 days .* --accept-long-run"):
        cli.check_fits("a run", 1.0, 3 * 86400.0, accept_long=False)
    cli.check_fits("a run", 1.0, 3 * 86400.0, accept_long=True)  # accepted knowingly
    with pytest.raises(cli.InputError, match="needs about"):  # memory is never waived
        cli.check_fits("a run", 20 * 2**30, 1.0, accept_long=True)


def test_seed_range():
    cli.check_seed(0)
    cli.check_seed(cli.MAX_SEED)
    for bad in (-1, cli.MAX_SEED + 1, 2**70):
        with pytest.raises(cli.InputError, match="--seed must be in"):
            cli.check_seed(bad)
    with pytest.raises(cli.InputError, match=f"\\[0, {cli.MAX_SEED - 3}\\]"):
        cli.check_seed(cli.MAX_SEED, lanes=4)


def test_output_folder_holds_one_run(tmp_path):
    folder = cli.OutputFolder(tmp_path / "out", ("a.csv", "b.json"))
    assert folder.kept() == f"nothing was written to {tmp_path / 'out'}"
    folder.claim()
    assert (tmp_path / "out" / cli.INCOMPLETE).exists()
    (tmp_path / "out" / "a.csv").write_text("1")
    (tmp_path / "out" / "notes.txt").write_text("the user's own file")
    assert "a.csv" in folder.kept() and cli.INCOMPLETE in folder.kept()
    folder.finish()
    assert not (tmp_path / "out" / cli.INCOMPLETE).exists()
    again = cli.OutputFolder(tmp_path / "out", ("a.csv", "b.json"))
    with pytest.raises(cli.InputError, match=r"already holds a run \(a.csv\); pass --overwrite"):
        again.claim()
    again.claim(overwrite=True)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [cli.INCOMPLETE, "notes.txt"]
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(cli.InputError, match="cannot write to output folder"):
        cli.OutputFolder(blocker / "sub", ()).claim()


class _Pipe(io.StringIO):
    def isatty(self) -> bool:
        return False


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_pipe_is_plain_lines_every_few_seconds(monkeypatch):
    clock = iter([0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 6.0])  # start, phase (2), one per update
    monkeypatch.setattr(cli.time, "perf_counter", lambda: next(clock))
    pipe = _Pipe()
    bar = cli.Progress(True, every_s=5.0, stream=pipe)
    bar.phase("flying")
    for done in (1, 2, 3, 4):
        bar.update(done, 10, f"step {done}")
    bar.close()
    lines = pipe.getvalue().splitlines()
    assert "\r" not in pipe.getvalue()
    assert lines[0] == "flying  0 s elapsed"  # the phase is shown at once
    assert [line.split(":")[1].split()[1] for line in lines[1:]] == ["1", "4"]  # t = 0 s and 6 s
    assert all(line.startswith("flying: step") and "left" in line for line in lines[1:])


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
    first = cli.OutputFolder(out, names)
    first.claim()
    (out / "a.csv").write_text("1")
    (out / "last").mkdir()
    (out / "last" / "p.json").write_text("{}")
    first.finish()
    again = cli.OutputFolder(out, names)
    with pytest.raises(cli.InputError, match=r"already holds a run \(a.csv, last/p.json\)"):
        again.claim()
    again.claim(overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == [cli.INCOMPLETE]  # last/ is gone too
    # Interrupted before it wrote anything: the marker goes, and the message says so.
    assert again.interrupted() == (f"nothing was written to {out} (--overwrite had removed the run "
                                   "it held)")
    assert out.is_dir() and not any(out.iterdir())
    # A folder the claim made is removed again; one that holds a file is described.
    fresh = cli.OutputFolder(tmp_path / "new", names)
    fresh.claim()
    assert fresh.interrupted() == f"nothing was written to {tmp_path / 'new'}"
    assert not (tmp_path / "new").exists()
    half = cli.OutputFolder(tmp_path / "half", names)
    half.claim()
    (tmp_path / "half" / "a.csv").write_text("1")
    assert half.interrupted() == (f"{tmp_path / 'half'} is marked {cli.INCOMPLETE} and holds a.csv; "
                                  "pass --overwrite to replace it")
    assert (tmp_path / "half" / cli.INCOMPLETE).exists()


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
