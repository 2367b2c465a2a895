"""User-facing errors: raised for bad input, reported by the CLI as one line."""


class NCDSError(ValueError):
    """Bad input from a user: wrong shape, non-finite value, unknown name or option."""


class SkillFileError(NCDSError):
    """A skill file that is missing, truncated, corrupt or not a skill file."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = path
