import io

from beliefloc_gym.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_draws_on_a_terminal_only():
    log = io.StringIO()
    assert list(progress_bar(range(5), file=log, desc="x")) == [0, 1, 2, 3, 4]
    assert log.getvalue() == ""                      # a redirected log stays clean

    tty = _Terminal()
    assert list(progress_bar(range(5), file=tty, desc="x")) == [0, 1, 2, 3, 4]
    assert "5/5" in tty.getvalue()

    off = _Terminal()
    assert list(progress_bar(range(3), file=off, enabled=False)) == [0, 1, 2]
    assert off.getvalue() == ""


def test_manual_bar_counts_updates():
    tty = _Terminal()
    with progress_bar(total=4, file=tty, unit="sample") as bar:
        bar.update(3)
        bar.update(1)
    assert "4/4" in tty.getvalue()
