"""Installing the Debian packages a test needs, when they are missing."""

from config.servers import ensure_debian_package

__all__ = ["ensure_debian_package"]
