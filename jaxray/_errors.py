"""Project error types. Configuration and input errors are ``ValueError`` subclasses whose message
names the file, the field (or line) and what was expected; the CLI prints them and exits with code 2."""


class JaxrayError(ValueError):
    """Base class of every input/configuration error jaxray raises on purpose."""


class SceneError(JaxrayError):
    """A scene file, mesh or scene field is missing, malformed or out of range."""


class ConfigError(JaxrayError):
    """An experiment/CLI configuration is malformed."""
