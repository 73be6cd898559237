"""Exceptions shared across toolpuppet.

    ToolpuppetError          base of every error the project raises on purpose
    ├── ConfigError          a configuration value (or a file it names) is wrong: carries file, key, reason
    └── ExpressionError      a posture-function expression is refused: carries text, column, token

Messages are meant for the person editing the profile, e.g.
``drill.toml: posture.table.nodes: must be strictly increasing``.
"""

from __future__ import annotations


def one_line(text: str) -> str:
    """`text` with newlines and other unprintable characters escaped (\\n, \\x00), so a message
    quoting a hostile file stays one line on the console."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class ToolpuppetError(Exception):
    """Base class of the errors toolpuppet raises deliberately."""


class ConfigError(ToolpuppetError):
    """A configuration error at key path `key` (e.g. ``posture.table.nodes``) of `file`.

    `file` is optional: the code that knows the file name attaches it with :meth:`with_file`.
    `key` may be None for a file-level problem (e.g. a corrupt model archive).
    """

    def __init__(self, key: str | None, reason: str, *, file: str | None = None) -> None:
        self.key = key
        self.reason = reason
        self.file = None if file is None else str(file)
        super().__init__(self._format())

    def _format(self) -> str:
        parts = [p for p in (self.file, self.key) if p]
        return one_line(": ".join([*parts, self.reason]))

    def with_file(self, file: str) -> "ConfigError":
        """The same error, naming `file` (a new instance; chain with ``raise ... from``)."""
        return type(self)(self.key, self.reason, file=file)

    def __reduce__(self):  # keep pickling/copying working with the keyword-only file
        return (_rebuild_config_error, (type(self), self.key, self.reason, self.file))


def _rebuild_config_error(cls, key, reason, file):
    return cls(key, reason, file=file)


class ExpressionError(ToolpuppetError):
    """An expression refused by the restricted evaluator.

    `column` is the 0-based character offset of the offending token in `text` (None when the
    problem is the whole text, e.g. its length); `token` is the offending token or name.
    """

    def __init__(
        self,
        message: str,
        *,
        text: str | None = None,
        column: int | None = None,
        token: str | None = None,
    ) -> None:
        self.text = text
        self.column = column
        self.token = token
        self.detail = message
        super().__init__(message)

    def __reduce__(self):
        return (
            _rebuild_expression_error,
            (type(self), self.detail, self.text, self.column, self.token),
        )


def _rebuild_expression_error(cls, message, text, column, token):
    return cls(message, text=text, column=column, token=token)
