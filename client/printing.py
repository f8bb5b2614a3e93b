"""What the command line prints: results on stdout (``console``), errors, warnings and
progress on stderr (``err_console``).

Neither console wraps lines: rich wraps at 80 columns when its output is not a terminal, so a
log file or a script reading stderr would see half a message on each line. An error is plain
text, never markup: a message naming a config section (``[guidance.grabber]``) or a value
(``[0, 0, 0, 1]``) is printed as it is, not swallowed as a style tag.
"""

from __future__ import annotations

from rich.console import Console
from rich.text import Text

console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True, highlight=False)


def error(message: str, label: str = "error") -> None:
    """``label: message`` on stderr, the label in red on a terminal, the message verbatim."""
    err_console.print(Text.assemble((label, "red"), ": ", message))


def warning(message: str) -> None:
    """``message`` on stderr in yellow on a terminal, verbatim."""
    err_console.print(Text(message, style="yellow"))


def plain(message: str) -> None:
    """``message`` on stderr, verbatim (progress, list items of an error)."""
    err_console.print(Text(message))


__all__ = ["console", "err_console", "error", "plain", "warning"]
