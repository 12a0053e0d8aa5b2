"""The built-in data files: topologies (``topologies/*.gml``) and run configs (``launch/*.yaml``).

They live once, in the checkout's top-level ``topologies/`` and ``launch/``
folders. pyproject.toml maps those folders into the wheel as ``dfl/topologies``
and ``dfl/launch``, so an installed wheel (``pip install .``) reads them as
package resources. An editable install cannot expose them that way (setuptools'
editable finder skips mapped folders without ``__init__.py``,
pypa/setuptools#4943); there, and with ``src`` on ``PYTHONPATH``, they are read
from the checkout, which is where the wheel's copies come from anyway.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: The checkout's root when this module runs from ``src/dfl`` (editable install or PYTHONPATH=src).
CHECKOUT = Path(__file__).resolve().parents[2]


def folder(name: str) -> Path:
    """The built-in folder ``name`` (``topologies`` or ``launch``): the installed package's copy,
    else the checkout's. Never raises: a missing file is reported by whoever opens it, with its path."""
    packaged = resources.files("dfl") / name
    # pip installs a wheel unpacked, so the package's resources are plain files; a zipped dfl would
    # need as_file() and a cleanup, which no caller here could hold on to.
    if isinstance(packaged, Path) and packaged.is_dir():
        return packaged
    return CHECKOUT / name


def path(folder_name: str, file_name: str) -> Path:
    """One built-in file, e.g. ``path("launch", "demo.yaml")``."""
    return folder(folder_name) / file_name
