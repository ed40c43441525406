"""User-facing errors: raised for user mistakes, printed by the CLI without a traceback."""


class OhsnError(Exception):
    """A problem the user can fix (bad file, bad flag, missing weights)."""


class ConfigError(OhsnError):
    """A configuration or scenario file is invalid; the message names the field."""


class WeightsError(OhsnError):
    """Model weights are missing or corrupt; the message names the file and the fix."""


def short_reason(exc: BaseException, limit: int = 120) -> str:
    """One line for a user: the exception's first line, shortened (torch's are paragraphs)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 1] + "…"
