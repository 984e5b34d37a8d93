"""Installing the Debian packages a test needs, when they are missing."""

from __future__ import annotations

import os
import shutil
import subprocess

_updated = False


def ensure_debian_package(package: str, binary: str) -> str:
    """Return the path of ``binary``, installing ``package`` with apt if needed."""
    global _updated
    found = shutil.which(binary) or (binary if os.path.exists(binary) else None)
    if found:
        return found
    sudo = [] if os.geteuid() == 0 else ["sudo", "-n"]
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    if not _updated:
        subprocess.run([*sudo, "apt-get", "update", "-qq"], check=True, env=env)
        _updated = True
    subprocess.run(
        [*sudo, "apt-get", "install", "-y", "-qq", "--no-install-recommends", package],
        check=True,
        env=env,
    )
    found = shutil.which(binary) or (binary if os.path.exists(binary) else None)
    if not found:
        raise RuntimeError(f"installed {package} but {binary} is still missing")
    return found
