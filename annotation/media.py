"""Serving media files with HTTP range requests, so video seeking works.

Django's static serve view answers every request with the whole file; a
browser that seeks or loops a video asks for byte ranges and expects 206.
"""

from __future__ import annotations

import mimetypes
import os
import re
from pathlib import Path

from django.conf import settings
from django.http import FileResponse, Http404, HttpResponse, StreamingHttpResponse
from django.utils._os import safe_join
from django.utils.http import http_date

_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")
_CHUNK = 64 * 1024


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
