"""The error the services raise for a request they refuse."""


class ServiceError(ValueError):
    """A request the service refuses; the message says what was wrong."""
