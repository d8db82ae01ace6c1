"""Exceptions the command line turns into exit codes and one-line messages."""


class HexaError(Exception):
    """Base class: a failure the user should see as one clear line, not a traceback."""

    exit_code = 1


class ConfigError(HexaError):
    """Bad usage or bad configuration (exit code 2).

    `source` is the file (or "command line"), `key` the dotted key path, `reason` what is wrong.
    """

    exit_code = 2

    def __init__(self, reason: str, source: str | None = None, key: str | None = None):
        self.reason = reason
        self.source = source
        self.key = key
        where = ""
        if source:
            where += f"{source}: "
        if key:
            where += f"{key}: "
        super().__init__(where + reason)


class AirframeError(ConfigError):
    """An airframe that cannot be used (for example, not fully actuated)."""


class MissingExtraError(HexaError):
    """An optional dependency (an extra) is not installed."""

    exit_code = 2

    def __init__(self, module: str, extra: str):
        super().__init__(
            f"this needs the optional package '{module}', which is not installed; "
            f"install it with: pip install 'hexa-offboard[{extra}]'  (or: pip install {module})"
        )


def require_matplotlib():
    """Import matplotlib with a headless backend, or raise a clear MissingExtraError."""
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtraError("matplotlib", "plot") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
