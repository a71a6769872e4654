"""Zip archives whose bytes depend on their content only (FMUs and SSP archives that build reproducibly).

:func:`zip_reproducibly` writes ``{name: bytes}`` with the names in order, one timestamp
(:func:`zip_date`: ``SOURCE_DATE_EPOCH`` when set, the reproducible-builds convention, else
1980-01-01 00:00, the earliest a zip can hold), fixed permissions (0755 under ``binaries/``,
0644 otherwise) and the Unix creator: building the same files twice gives the same bytes.
"""

import os
import time
import zipfile
from pathlib import Path

__all__ = ["zip_reproducibly", "zip_date", "generation_time"]

_EPOCH_1980 = 315532800


def zip_date():
    """The timestamp of every member: ``SOURCE_DATE_EPOCH`` (UTC) if set, else 1980-01-01 00:00."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch:
        return time.gmtime(max(int(epoch), _EPOCH_1980))[:6]
    return (1980, 1, 1, 0, 0, 0)


def generation_time():
    """``generationDateAndTime`` of a model description: from ``SOURCE_DATE_EPOCH``, or None (not written)."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(int(epoch))) if epoch else None


def zip_reproducibly(path, files, stored=()):
    """Write ``{name: bytes}`` to the zip archive ``path`` (a temporary name first, then renamed).

    ``stored`` names are not compressed (FMUs inside an SSP archive).  Returns the path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    date = zip_date()
    try:
        with zipfile.ZipFile(tmp, "w") as z:
            for name in sorted(files):
                info = zipfile.ZipInfo(name, date_time=date)
                info.create_system = 3
                info.external_attr = (0o100755 if name.startswith("binaries/") else 0o100644) << 16
                data = files[name]
                if name in stored:
                    info.compress_type = zipfile.ZIP_STORED
                    z.writestr(info, data)
                else:
                    info.compress_type = zipfile.ZIP_DEFLATED
                    z.writestr(info, data, compresslevel=9)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
