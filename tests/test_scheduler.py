"""`armbound sweep --scheduler`: an address that is not a scheduler's, or a listener that is not
Dask, is one line on stderr, status 2, before anything is written or within the stated timeout."""

from __future__ import annotations

import pytest
from conftest import PAPER, one_error_line

from armbound.cli import main


@pytest.mark.parametrize(
    "address", ["tcp//nohost:8786", "tcp://host:99999", "http://host:8786", "tcp://:8786", "nonsense"]
)
def test_a_malformed_scheduler_address_is_refused_before_anything_is_written(tmp_path, capsys, address):
    s = tmp_path / "s.toml"
    s.write_text(f'base = "{PAPER["B"]}"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
    out = tmp_path / "o"
    assert main(["sweep", str(s), "--no-progress", "-o", str(out), "--scheduler", address]) == 2
    line = one_error_line(capsys)
    assert "--scheduler" in line and "not a scheduler address" in line
    assert not out.exists()


def test_a_listener_that_is_not_dask_fails_within_the_timeout(tmp_path, capsys):
    """A TCP listener that accepts and never speaks: one line, within the stated timeout."""
    import socket
    import threading
    import time

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []
    stop = threading.Event()

    def accept():
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    threading.Thread(target=accept, daemon=True).start()
    s = tmp_path / "s.toml"
    s.write_text(f'base = "{PAPER["B"]}"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
    start = time.monotonic()
    try:
        code = main(
            [
                "sweep",
                str(s),
                "--no-progress",
                "-o",
                str(tmp_path / "o"),
                "--scheduler",
                f"tcp://127.0.0.1:{srv.getsockname()[1]}",
                "--scheduler-timeout",
                "2",
            ]
        )
    finally:
        stop.set()
        for c in held:
            c.close()
        srv.close()
    assert code == 2
    assert "--scheduler tcp://127.0.0.1:" in one_error_line(capsys)
    assert time.monotonic() - start < 2 + 5 + 10
