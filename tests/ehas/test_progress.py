"""Progress goes to stderr (a bar on a terminal, lines otherwise), never to stdout."""

from __future__ import annotations

import io

import pytest

from ehas.progress import Progress, progress_for_cli


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_on_a_terminal_writes_only_to_its_stream(capsys: pytest.CaptureFixture) -> None:
    term = _Terminal()
    bar = Progress(True, term)
    assert bar.bar
    bar.plan(3, "compare")
    with bar.stage("bump: lqr"):
        pass
    bar.advance("bump: rmpc")
    with bar.stage("figures"):
        pass
    bar.close()
    text = term.getvalue()
    assert "3/3" in text and "figures" in text   # the last stage named, all counted
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""


def test_lines_off_a_terminal_and_silence_when_disabled(capsys: pytest.CaptureFixture) -> None:
    log = io.StringIO()
    lines = Progress(True, log)
    assert not lines.bar
    with lines.stage("simulate"):
        pass
    assert log.getvalue().startswith("stage simulate …") and "done in" in log.getvalue()
    quiet = Progress(False, log)
    with quiet.stage("nothing"):
        pass
    quiet.advance("nothing")
    assert "nothing" not in log.getvalue()
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("tty, json_output, asked, shown", [
    (True, False, False, True),     # a terminal: shown
    (True, True, False, False),     # --json: quiet
    (False, False, False, False),   # stderr redirected: quiet
    (False, True, True, True),      # --progress: shown anyway
])
def test_cli_rule(tty: bool, json_output: bool, asked: bool, shown: bool) -> None:
    stream = _Terminal() if tty else io.StringIO()
    assert progress_for_cli(json_output=json_output, asked=asked, stream=stream).enabled is shown
