"""Bringing recordings from other loggers in: one entry point for every format."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._files import written_whole
from ..hand import HandModel
from ..timeseries import Stream
from ._import_mapping import ImportOptions, build_streams
from ._import_quality import ImportReport

__all__ = ["FORMATS", "ImportedSession", "import_recording"]

#: Format name -> (file suffix, what it is).
FORMATS = {
    "study-csv": (".csv", "the study's ROS logging node's CSV (save_to_file_all.py)"),
    "ros1-bag": (".bag", "a ROS 1 bag (read with rosbags)"),
    "xdf": (".xdf", "an XDF file, e.g. from LabRecorder (read with pyxdf)"),
}


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file, hex (kept with the session: which file it came from)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(eq=False)
class ImportedSession:
    """A recording from another logger, as handtool streams.

    Duck-types a :class:`~handtool.recording.Recording` where the alignment
    needs it (``streams``, ``hand_model``, ``path``, :meth:`calibration`),
    so :func:`~handtool.alignment.build_dataset` takes it directly.

    Attributes
    ----------
    path : Path
        The file it was read from.
    streams : dict of str to Stream
        ``"imu"``, ``"polaris"``, ``"hx711"`` (the jaw) and
        ``"joint_angles"`` (the logger's own joint angles, degrees), each
        present when the file had it.
    calibrations : dict
        ``"jaw"``: counts to degrees.
    report : ImportReport
    options : ImportOptions
    """

    path: Path
    streams: dict[str, Stream]
    calibrations: dict[str, Any]
    report: ImportReport
    options: ImportOptions

    @property
    def hand_model(self) -> HandModel:
        return self.options.model

    @property
    def name(self) -> str:
        return self.path.stem

    def calibration(self, name: str) -> Any:
        """A calibration of the import (``"jaw"``); KeyError if none."""
        try:
            return self.calibrations[name]
        except KeyError:
            raise KeyError(
                f"no calibration {name!r} in the import of {str(self.path)!r}; it "
                f"holds {sorted(self.calibrations)!r}."
            ) from None

    def metadata(self) -> dict[str, dict[str, Any]]:
        """The ``handtool.import`` record the session file keeps."""
        return {
            "handtool.import": {
                "source": str(self.path),
                "source_name": self.path.name,
                "source_sha256": file_digest(self.path),
                "format": self.report.format,
                "clock": "log_time is the source's own time (ROS time, LSL time), "
                "ns; counter is that time in microseconds",
                "options": self.options.to_dict(),
                "report": self.report.to_dict(),
            }
        }

    def write(
        self, path: str | Path, *, overwrite: bool = False, notes: str = ""
    ) -> Path:
        """Write the session as MCAP, atomically (nothing left if it fails).

        Parameters
        ----------
        path : str or Path
            The ``.mcap`` file.
        overwrite : bool, default=False
            Replace an existing file; otherwise an existing one is an error.
        notes : str, default=""
        """
        from ._convert import write_session

        out = Path(path)
        if out.exists() and not overwrite:
            raise FileExistsError(
                f"{str(out)!r} exists; pass overwrite=True (--overwrite) to replace it."
            )
        missing = [s for s in ("imu", "polaris") if s not in self.streams]
        if missing:
            raise ValueError(
                f"{self.path.name}: no {' and no '.join(missing)} data found; a "
                f"session needs the glove and the tracker. {self.report}"
            )
        with written_whole(out) as partial:
            write_session(
                partial,
                self.streams,
                metadata=self.metadata(),
                hand_model=self.hand_model,
                calibrations=dict(self.calibrations),
                notes=notes or f"imported from {self.path.name}",
                overwrite=True,
                fsync=False,
            )
        return out


def _format_of(path: Path, fmt: str | None) -> str:
    if fmt is not None:
        if fmt not in FORMATS:
            raise ValueError(f"format {fmt!r} is not one of {sorted(FORMATS)!r}.")
        return fmt
    for name, (suffix, _) in FORMATS.items():
        if path.suffix.lower() == suffix:
            return name
    known = ", ".join(f"{s} ({n})" for n, (s, _) in FORMATS.items())
    raise ValueError(
        f"{path.name}: cannot tell its format from the suffix {path.suffix!r}; "
        f"handtool imports {known}."
    )


def import_recording(
    path: str | Path,
    *,
    format: str | None = None,
    options: ImportOptions | None = None,
    **mapping: Any,
) -> ImportedSession:
    """Read a recording made by another logger as handtool streams.

    Parameters
    ----------
    path : str or Path
        A study CSV log (``.csv``), a ROS 1 bag (``.bag``) or an XDF file
        (``.xdf``).
    format : {"study-csv", "ros1-bag", "xdf"}, optional
        By default from the file's suffix.
    options : ImportOptions, optional
        Names, conventions and units; or give its fields as keywords.
    **mapping
        :class:`ImportOptions` fields (``names``, ``imu_order``,
        ``jaw_channel``, ``jaw_calibration``, ``euler``, ``angle_unit``,
        ``pose_orientation``, ``position_unit``, ``max_jump_s``,
        ``hand_model``).

    Returns
    -------
    session : ImportedSession
        Its ``streams`` are what a recorded session holds (``imu``,
        ``polaris``, ``hx711``, plus the logger's ``joint_angles``); its
        ``report`` says what was dropped and why; :meth:`~ImportedSession.write`
        writes it as a session file, and
        :func:`~handtool.alignment.build_dataset` takes it as it is.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = pathlib.Path(d) / "log.txt"
    ...     _ = p.write_text("")
    ...     import_recording(p)
    Traceback (most recent call last):
    ...
    ValueError: log.txt: cannot tell its format from the suffix '.txt'; ...
    """
    p = Path(path)
    fmt = _format_of(p, format)
    if not p.is_file():
        raise FileNotFoundError(f"{str(path)!r}: no such file.")
    if options is None:
        options = ImportOptions(**mapping)
    elif mapping:
        raise TypeError("give options= or its fields as keywords, not both.")
    report = ImportReport(str(p), fmt)
    if fmt == "study-csv":
        from ._import_csv import read_study_csv

        channels = read_study_csv(p, options, report)
    elif fmt == "ros1-bag":
        from ._import_bag import read_ros1_bag

        channels = read_ros1_bag(p, options, report)
    else:
        from ._import_xdf import read_xdf

        channels = read_xdf(p, options, report)
    streams, calibrations = build_streams(channels, options, report)
    return ImportedSession(
        path=p,
        streams=streams,
        calibrations=calibrations,
        report=report,
        options=options,
    )
