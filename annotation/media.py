"""Serving media files with HTTP range requests, so video seeking works.

Django's static serve view answers every request with the whole file; a
browser that seeks or loops a video asks for byte ranges and expects 206.

Ranges follow RFC 9110 (section 14): one byte range gets 206; a header this
server does not use (another unit, bad syntax, several ranges, a number of
more than 18 digits) is ignored and the whole file is sent with 200; a single
range that starts past the end (or a suffix of zero bytes) gets 416.

Validators. Every file has a strong ``ETag``: a keyed hash (SECRET_KEY) of
its path, size and modification time, so it changes with the file and tells
nothing about it. Files other than the questionnaire videos also get a
``Last-Modified``. The questionnaire videos (`QUESTIONNAIRE_VIDEOS`) get no
date at all: the three videos of a set are written one after another, so
their dates differ, and an evaluator must not be able to rank them by
anything but the motion (the set's videos are also written in a random order
and padded to one size, `learning.evaluation.video_sets.render_video_set`; their names
are random, and the ETag is opaque). ``If-Range`` is honoured with either
validator the file has: a matching ETag, or a date equal to the
``Last-Modified`` of a file last changed more than a second ago (RFC 9110
8.8.2.2: a date within the current second may cover two versions, so it is
weak); anything else, a date for a questionnaire video included, gets the
whole file. ``If-None-Match`` and ``If-Modified-Since`` get 304 in the same
way (Django's `get_conditional_response`); for an undated video a date is
never compared, so no conditional header can tell its time either.

With a remote media storage (ALIGNDIFF_MEDIA_STORAGE=s3), the pair and
questionnaire videos are published to it after rendering and a request for
one is redirected to a signed URL of the bucket, which answers the range
requests itself. The bucket dates each object by its upload, so a video set's
files are uploaded in a random order (`annotation.services.questionnaires`).
"""

from __future__ import annotations

import mimetypes
import re
import time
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
from django.utils.cache import get_conditional_response
from django.utils.crypto import salted_hmac
from django.utils.http import http_date, parse_http_date_safe

# One range-spec (RFC 9110 14.1.1): "first-last", "first-" or "-suffix". ASCII
# digits only (``\d`` would take other scripts' digits), and at most 18 of
# them: no file here is an exabyte, and int() refuses numbers of thousands.
_RANGE_SPEC = re.compile(r"([0-9]{0,18})-([0-9]{0,18})")
_CHUNK = 64 * 1024
# What a remote media storage holds; the rest of MEDIA_ROOT stays local.
PUBLISHED = ("videos/",)
# The questionnaires' videos: served with no date (see the module docstring).
QUESTIONNAIRE_VIDEOS = "videos/questionnaires/"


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


class _Unsatisfiable(Exception):
    """A single byte range that selects nothing of the file (416)."""


def _requested_range(header: str, size: int) -> tuple[int, int] | None:
    """(first, last) byte of the one range a Range header asks for, or None
    when the header is to be ignored and the whole file sent.

    Raises `_Unsatisfiable` for a single range that starts at or past ``size``
    or asks for the last 0 bytes.
    """
    unit, equals, ranges = header.strip().partition("=")
    if not equals or unit.lower() != "bytes":
        return None  # not a byte range: RFC 9110 says to ignore it
    # A list may have empty elements and spaces around its commas (5.6.1).
    specs = [spec.strip(" \t") for spec in ranges.split(",")]
    specs = [spec for spec in specs if spec]
    if len(specs) != 1:
        return None  # several ranges (or none): the whole file instead
    match = _RANGE_SPEC.fullmatch(specs[0])
    if match is None:
        return None
    first, last = match.groups()
    if first:
        start = int(first)
        if last and int(last) < start:
            return None  # an invalid range-spec
        if start >= size:
            raise _Unsatisfiable
        return start, min(int(last), size - 1) if last else size - 1
    if not last:
        return None  # "bytes=-"
    suffix = int(last)
    if suffix == 0 or size == 0:
        raise _Unsatisfiable
    return max(size - suffix, 0), size - 1


def _etag(path: Path, stat) -> str:
    value = f"{path}:{stat.st_size}:{stat.st_mtime_ns}"
    return '"' + salted_hmac("annotation.media.etag", value).hexdigest()[:32] + '"'


def _if_range_holds(if_range: str, *, etag: str, last_modified: float | None) -> bool:
    """Whether an If-Range validator matches the file (RFC 9110 13.1.5)."""
    if if_range.startswith('"'):
        return if_range == etag  # strong comparison; W/"..." never matches
    if last_modified is None:
        return False
    date = parse_http_date_safe(if_range)
    # A date is a strong validator only once its second is over (8.8.2.2).
    return date == int(last_modified) and time.time() >= int(last_modified) + 1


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
    stat = path.stat()
    size = stat.st_size
    # As the file was found: "videos/./questionnaires/x" is a questionnaire video.
    inside = path.relative_to(Path(safe_join(settings.MEDIA_ROOT))).as_posix()
    last_modified = None if inside.startswith(QUESTIONNAIRE_VIDEOS) else stat.st_mtime
    etag = _etag(path, stat)
    conditional = get_conditional_response(
        request,
        etag=etag,
        last_modified=int(last_modified) if last_modified is not None else None,
    )
    if conditional is not None:  # 304, or 412 for a failed If-Match
        return _with_validators(conditional, etag, last_modified)
    content_type = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    header = request.headers.get("Range", "")
    if_range = request.headers.get("If-Range")
    if if_range is not None and not _if_range_holds(
        if_range.strip(), etag=etag, last_modified=last_modified
    ):
        header = ""  # the client's part is of another version: send it all
    try:
        byte_range = _requested_range(header, size) if header else None
    except _Unsatisfiable:
        response = HttpResponse(status=416)
        response["Content-Range"] = f"bytes */{size}"
        return response
    if byte_range is not None:
        start, end = byte_range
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
    return _with_validators(response, etag, last_modified)


def _with_validators(response, etag: str, last_modified: float | None):
    response["Cache-Control"] = "private, max-age=3600"
    response["ETag"] = etag
    if last_modified is not None:
        response["Last-Modified"] = http_date(last_modified)
    return response
