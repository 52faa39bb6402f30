"""Error types shared by every layer.

``UserError`` is bad input from the user (a config, a bundle, a dataset, a policy):
the CLI prints its message and exits 2. Anything else is a bug and gets a traceback.
"""


class UserError(Exception):
    """Bad input; the message names the file / row / field and what was expected."""


class ConfigError(UserError):
    """A config file or value is invalid."""


class BundleError(UserError):
    """An evidence bundle is malformed (schema, hashes, references)."""


class ArtifactError(UserError):
    """A stage artifact another stage reads is missing, truncated or malformed."""


class TraceError(UserError):
    """The objective catalogue or the claims file is malformed or inconsistent."""


class PolicyError(UserError):
    """A gate policy file is malformed."""
