"""Download a source's Debian package (``apt-get download``, no install) and extract only the paths it needs.

Layout under the output folder: ``debs/<package>_<version>_all.deb`` and ``raw/<source>/<path inside the
package>`` (``dpkg-deb --fsys-tarfile deb | tar -x --wildcards <members>``). A package already in ``debs/`` is
not downloaded again. Needs apt sources that carry the package (Debian bookworm main) and, for downloading,
fresh package lists (``apt-get update``; ``make meshes`` runs it).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from training.meshes.sources import Source


def find_deb(debs: Path, package: str) -> Path | None:
    """The newest downloaded .deb of ``package`` in ``debs``, or None."""
    found = sorted(debs.glob(f"{package}_*.deb"))
    return found[-1] if found else None


def download(source: Source, debs: Path) -> Path:
    """The source's .deb in ``debs``, downloaded with ``apt-get download`` when not there yet."""
    debs.mkdir(parents=True, exist_ok=True)
    existing = find_deb(debs, source.package)
    if existing is not None:
        return existing
    result = subprocess.run(["apt-get", "download", source.package], cwd=debs, capture_output=True, text=True)
    deb = find_deb(debs, source.package)
    if result.returncode != 0 or deb is None:
        raise RuntimeError(f"apt-get download {source.package} failed ({result.stderr.strip()[-300:]}); run "
                           f"apt-get update, and check that Debian bookworm main is in the apt sources")
    return deb


def extract(source: Source, deb: Path, raw: Path) -> Path:
    """Extract the source's member patterns of ``deb`` into ``raw/<source.name>``; returns that folder."""
    target = raw / source.name
    target.mkdir(parents=True, exist_ok=True)
    tar_args = ["tar", "-x", "-C", str(target), "--wildcards", *(f"--exclude={e}" for e in source.exclude),
                *source.members]
    with subprocess.Popen(["dpkg-deb", "--fsys-tarfile", str(deb)], stdout=subprocess.PIPE) as unpack:
        result = subprocess.run(tar_args, stdin=unpack.stdout, capture_output=True, text=True)
        unpack.stdout.close()
    if unpack.returncode not in (0, None) or result.returncode != 0:
        raise RuntimeError(f"extracting {source.members} from {deb} failed: {result.stderr.strip()[-300:]}")
    return target


def fetch(source: Source, out: Path) -> Path:
    """Download (when needed) and extract one source under ``out``; returns ``out/raw/<source.name>``."""
    return extract(source, download(source, out / "debs"), out / "raw")
