import io

from beliefloc_gym.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_on_a_terminal_redraws_in_place():
    tty = _Terminal()
    assert list(progress_bar(range(5), file=tty, desc="x")) == [0, 1, 2, 3, 4]
    assert "5/5" in tty.getvalue() and "\r" in tty.getvalue()


def test_bar_in_a_log_writes_plain_lines_and_only_for_long_work():
    quick = io.StringIO()
    assert list(progress_bar(range(5), file=quick, desc="x")) == [0, 1, 2, 3, 4]
    assert quick.getvalue() == ""                    # shorter than the delay: nothing at all

    log = io.StringIO()                              # as if every step took longer than the interval
    assert list(progress_bar(range(3), file=log, desc="x", delay=0, mininterval=0, miniters=1)) == [0, 1, 2]
    text = log.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    assert len(lines) >= 2 and all(line.startswith("x:") for line in lines) and "3/3" in lines[-1]
    assert len(set(lines)) == len(lines)             # the closing redraw is not repeated


def test_disabled_bar_is_silent_everywhere():
    off = _Terminal()
    assert list(progress_bar(range(3), file=off, enabled=False)) == [0, 1, 2]
    assert off.getvalue() == ""


def test_manual_bar_counts_updates():
    tty = _Terminal()
    with progress_bar(total=4, file=tty, unit="sample") as bar:
        bar.update(3)
        bar.update(1)
    assert "4/4" in tty.getvalue()
