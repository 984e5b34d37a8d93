"""Serving media files with HTTP range requests, so video seeking works.

Django's static serve view answers every request with the whole file; a
browser that seeks or loops a video asks for byte ranges and expects 206.

With a remote media storage (ALIGNDIFF_MEDIA_STORAGE=s3), the pair videos are
published to it after rendering and a request for one is redirected to a
signed URL of the bucket, which answers the range requests itself.
"""

from __future__ import annotations

import mimetypes
import os
import re
from pathlib import Path

from django.conf import settings
from django.core.files import File
from django.core.files.storage import FileSystemStorage, storages
from django.http import (
    FileResponse,
    Http404,
    HttpResponse,
    HttpResponseRedirect,
    StreamingHttpResponse,
)
from django.utils._os import safe_join
from django.utils.http import http_date

_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")
_CHUNK = 64 * 1024
# What a remote media storage holds; the rest of MEDIA_ROOT stays local.
PUBLISHED = ("videos/",)


def _remote_storage():
    """The media storage when it is not MEDIA_ROOT itself, else None."""
    storage = storages["default"]
    return None if isinstance(storage, FileSystemStorage) else storage


def media_publish(*, relative_path: str) -> None:
    """Copy a file written under MEDIA_ROOT to a remote media storage (a no-op
    when the storage is MEDIA_ROOT)."""
    storage = _remote_storage()
    if storage is None or not relative_path.startswith(PUBLISHED):
        return
    with open(Path(settings.MEDIA_ROOT) / relative_path, "rb") as handle:
        stored = storage.save(relative_path, File(handle))
    if stored != relative_path:
        raise RuntimeError(f"the media storage stored {relative_path} as {stored}")


class _RangeFile:
    """A file object that yields only ``length`` bytes from ``start``."""

    def __init__(self, path: Path, start: int, length: int):
        self._handle = open(path, "rb")
        self._handle.seek(start)
        self._left = length

    def __iter__(self):
        while self._left > 0:
            chunk = self._handle.read(min(_CHUNK, self._left))
            if not chunk:
                break
            self._left -= len(chunk)
            yield chunk

    def close(self) -> None:
        self._handle.close()


def media_response(request, relative_path: str) -> HttpResponse | StreamingHttpResponse:
    storage = _remote_storage()
    if storage is not None and relative_path.startswith(PUBLISHED):
        if ".." in Path(relative_path).parts:
            raise Http404("no such media file")
        response = HttpResponseRedirect(storage.url(relative_path))
        # Shorter than the signature's life, so a cached redirect still works.
        response["Cache-Control"] = "private, max-age=300"
        return response
    try:
        path = Path(safe_join(settings.MEDIA_ROOT, relative_path))
    except Exception as exc:  # SuspiciousFileOperation for ../ and absolute paths
        raise Http404("no such media file") from exc
    if not path.is_file():
        raise Http404("no such media file")
    size = path.stat().st_size
    content_type = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    header = request.headers.get("Range", "")
    match = _RANGE.match(header.strip()) if header else None
    if header and not match:
        response = HttpResponse(status=416)
        response["Content-Range"] = f"bytes */{size}"
        return response
    if match:
        first, last = match.groups()
        if first == "" and last == "":
            response = HttpResponse(status=416)
            response["Content-Range"] = f"bytes */{size}"
            return response
        if first == "":  # the last N bytes
            start, end = max(size - int(last), 0), size - 1
        else:
            start = int(first)
            end = min(int(last), size - 1) if last else size - 1
        if start >= size or start > end:
            response = HttpResponse(status=416)
            response["Content-Range"] = f"bytes */{size}"
            return response
        length = end - start + 1
        response = StreamingHttpResponse(
            _RangeFile(path, start, length), status=206, content_type=content_type
        )
        response["Content-Range"] = f"bytes {start}-{end}/{size}"
        response["Content-Length"] = str(length)
    else:
        response = FileResponse(open(path, "rb"), content_type=content_type)
        response["Content-Length"] = str(size)
    response["Accept-Ranges"] = "bytes"
    response["Cache-Control"] = "private, max-age=3600"
    response["Last-Modified"] = http_date(os.path.getmtime(path))
    return response
