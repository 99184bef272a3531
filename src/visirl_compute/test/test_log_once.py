from visirl_compute.log_once import LogOnce


class _Logger:
    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(("info", text))

    def warning(self, text):
        self.lines.append(("warning", text))

    def error(self, text):
        self.lines.append(("error", text))


def test_each_kind_is_logged_once_at_its_level_and_counted():
    logger = _Logger()
    once = LogOnce(logger)
    for _ in range(3):
        once("nan", "a NaN in /joint_states")
    once("size", "wrong size", level="error")
    once("late", "late", level="info")
    assert once.counts == {"nan": 3, "size": 1, "late": 1}
    assert [lvl for lvl, _ in logger.lines] == ["warning", "error", "info"]
    assert logger.lines[0][1] == "a NaN in /joint_states (further 'nan' problems are counted, not logged)"


def test_a_plain_callable_and_a_note_of_its_own():
    lines = []
    once = LogOnce(lines.append, note="counted as skipped_{kind}")
    once("q", "Q is NaN")
    once("q", "Q is NaN")
    assert lines == ["Q is NaN (counted as skipped_q)"] and once.counts == {"q": 2}
