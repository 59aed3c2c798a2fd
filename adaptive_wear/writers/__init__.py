"""One small writer per output format; every file goes through :mod:`.atomic`.

- :mod:`.atomic`: ``atomic_path``, ``atomic_write``, ``write_text_atomic``,
  ``write_json_atomic``
- :mod:`.vtp`: stage surfaces (``stage_000.vtp``): ``write_vtp``, ``read_vtp``
- :mod:`.vtu`: the same stages for meshio (``stage_000.vtu``): ``write_vtu``, ``read_vtu``
- :mod:`.pvd`: ParaView time series (``wear.pvd``): ``write_pvd``, ``read_pvd``
- :mod:`.tables`: CSV (``history.csv``, ``cycle_000.csv``): ``write_csv``, ``read_csv``
- :mod:`.plots`: PNG figures: ``plot_history``, ``plot_wear_map``,
  ``plot_predicted_vs_measured``, ``plot_histogram``, ``plot_tornado``

Plots import matplotlib on first use and the .pvd writer its XML modules, so importing this
package stays light.
"""

from __future__ import annotations

from adaptive_wear.writers.atomic import (
    atomic_path,
    atomic_write,
    to_jsonable,
    write_json_atomic,
    write_text_atomic,
)
from adaptive_wear.writers.tables import read_csv, write_csv
from adaptive_wear.writers.vtp import read_vtp, write_vtp
from adaptive_wear.writers.vtu import read_vtu, write_vtu

_PLOTS = (
    "plot_history",
    "plot_wear_map",
    "plot_predicted_vs_measured",
    "plot_histogram",
    "plot_tornado",
)

__all__ = [
    "atomic_path",
    "atomic_write",
    "write_text_atomic",
    "write_json_atomic",
    "to_jsonable",
    "write_vtp",
    "read_vtp",
    "write_vtu",
    "read_vtu",
    "write_pvd",
    "read_pvd",
    "write_csv",
    "read_csv",
    *_PLOTS,
]


#: read_pvd and write_pvd are imported at first use: ``.pvd`` imports xml.sax.saxutils,
#: which imports urllib.request, http.client, ssl and email (0.05 CPU s of every command's
#: imports, issue 15) while only a long-term run writes a .pvd
_PVD = ("read_pvd", "write_pvd")


def __getattr__(name: str):
    if name in _PLOTS:
        from adaptive_wear.writers import plots

        return getattr(plots, name)
    if name in _PVD:
        from adaptive_wear.writers import pvd

        return getattr(pvd, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
