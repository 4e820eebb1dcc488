"""Typed errors of the library.  The CLI turns each into one clear line on stderr."""


class LghError(Exception):
    """Base of all errors the CLI reports without a traceback."""


class SceneError(LghError):
    """A case file is invalid: the message names the file, the field and the reason."""


class EngineNotFound(LghError):
    """The LIGGGHTS binary (or mpirun) is not installed or not runnable."""


class RunFailed(LghError):
    """An engine run failed; the message carries the engine's own error line."""


class ProfileError(LghError):
    """A run profile (profiles.toml) is invalid or unknown: names the file, the field and the reason."""


class SchedulerError(LghError):
    """The batch scheduler (Slurm) is missing or refused a command; carries its own message."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM; the message says what was recorded (the CLI prints it)."""
