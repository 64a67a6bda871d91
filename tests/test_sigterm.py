"""SIGTERM unwinds a ``teachers`` command like Ctrl-C: its ``finally`` blocks run, exit 143."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import click
import pytest

from teachers.cli import main as cli_main


@pytest.fixture
def sigterm_restored() -> Iterator[None]:
    before = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, before)


def _run_main_with(command: click.Command, monkeypatch: pytest.MonkeyPatch) -> int:
    cli_main.cli.add_command(command)
    monkeypatch.setattr(sys, "argv", ["teachers", command.name or ""])
    try:
        with pytest.raises(SystemExit) as exited:
            cli_main.main()
    finally:
        cli_main.cli.commands.pop(command.name or "", None)
    return int(exited.value.code or 0)


def test_sigterm_runs_the_commands_finally_and_exits_143(
        sigterm_restored: None, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    events: list[str] = []

    @click.command(name="sigterm-probe")
    def probe() -> None:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
            events.append("slept through")
        finally:
            events.append("finally")

    assert _run_main_with(probe, monkeypatch) == 143
    assert events == ["finally"]
    assert capsys.readouterr().err.strip().endswith("terminated")


def test_ctrl_c_still_aborts_with_130(sigterm_restored: None, monkeypatch: pytest.MonkeyPatch,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    @click.command(name="interrupt-probe")
    def probe() -> None:
        raise KeyboardInterrupt

    assert _run_main_with(probe, monkeypatch) == 130
    assert capsys.readouterr().err.strip().endswith("aborted")


def test_a_real_process_unwinds_on_sigterm(tmp_path: Path) -> None:
    marker = os.path.join(str(tmp_path), "cleaned")
    code = ("import sys, time\n"
            "from teachers.cli.main import Terminated, install_sigterm_handler\n"
            "install_sigterm_handler()\n"
            "try:\n"
            "    print('ready', flush=True)\n"
            "    time.sleep(60)\n"
            "except Terminated:\n"
            "    sys.exit(143)\n"
            "finally:\n"
            f"    open({marker!r}, 'w').write('yes')\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 143
    with open(marker) as handle:
        assert handle.read() == "yes"
