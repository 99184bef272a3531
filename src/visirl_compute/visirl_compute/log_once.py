"""Log each kind of problem once, then count it silently (no rclpy): a stream of bad messages or skipped updates
cannot flood the log, while every occurrence stays visible in `counts`."""

from __future__ import annotations


class LogOnce:
    """`once(kind, text, level="warning")` logs `text` the first time `kind` occurs and counts every time.

    `logger` is an rclpy logger (or anything with info / warning / error methods) or a plain callable taking the
    text (print, a progress bar's write). `note` is appended to the first message; it may name `{kind}`.
    """

    def __init__(self, logger, note: str = "further '{kind}' problems are counted, not logged"):
        self._logger = logger
        self._note = note
        self.counts: dict[str, int] = {}

    def __call__(self, kind: str, text: str, level: str = "warning") -> None:
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n > 1:
            return
        text = f"{text} ({self._note.format(kind=kind)})"
        if not hasattr(self._logger, "warning"):
            self._logger(text)
        # One call site per severity: rclpy refuses one site logging at several severities.
        elif level == "info":
            self._logger.info(text)
        elif level == "error":
            self._logger.error(text)
        else:
            self._logger.warning(text)
