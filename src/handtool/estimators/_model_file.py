"""The model file: a fitted estimator and its model card, loaded without running code.

A model file is a zip archive of two members:

- ``card.json``: the format version and the model card (versions, inputs,
  targets, training sessions, scores, notes), plain JSON, read without
  touching the model;
- ``model.skops``: the estimator, written by :mod:`skops.io`. skops stores
  an object tree as JSON plus numpy arrays (``allow_pickle=False``) and, on
  load, rebuilds only types it is told to trust; nothing in the file is
  unpickled and no function named in it is called. The torch networks keep
  their weights in that tree as plain float32 arrays (their
  ``__getstate__``), so no torch pickle is involved either.

Types trusted without asking: handtool's and scikit-learn's estimators and
the few value classes they hold, numpy's arrays, dtypes, scalars and random
states (and skops's own safe built-ins); never a function, since skops may
call a type it rebuilds (see ``_trust``). Anything else is refused by name.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._json import json_default
from ..exceptions import HandtoolError
from ._trust import check_loaded_trees, is_trusted_type

__all__ = [
    "FORMAT_VERSION",
    "ModelFileError",
    "PickleLoadWarning",
    "UntrustedModelError",
    "load_model",
    "read_model_card",
    "save_model",
]

#: The model-file format this handtool writes (and the newest it reads).
FORMAT_VERSION = 1
_FORMAT = "handtool.model"
_CARD = "card.json"
_MODEL = "model.skops"
#: The packages whose classes a model file may hold without asking (which of
#: their classes: ``_trust.is_trusted_type``).
TRUSTED_PACKAGES = ("handtool", "sklearn", "numpy")


class ModelFileError(HandtoolError, ValueError):
    """A file that is not a model file handtool can load, and why.

    ``cli_message`` says the same in the command line's flags.
    """

    def __init__(self, message: str, cli_message: str | None = None) -> None:
        super().__init__(message)
        self.cli_message = message if cli_message is None else cli_message


class UntrustedModelError(ModelFileError):
    """A model file names types outside the allow-list; ``types`` lists them."""

    def __init__(
        self, message: str, cli_message: str, types: Sequence[str] = ()
    ) -> None:
        super().__init__(message, cli_message)
        self.types = list(types)


class PickleLoadWarning(UserWarning):
    """A pickle was loaded (the user trusted it): it could have run any code.

    ``cli_message`` says the same in the command line's flags.
    """

    cli_message = ""


def _versions() -> dict[str, str]:
    import sklearn

    from .. import __version__

    out = {
        "handtool": __version__,
        "scikit-learn": sklearn.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    try:
        import torch

        out["torch"] = torch.__version__
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    return out


def _plain(value: Any, key: str) -> Any:
    """A card value as plain JSON data (numpy scalars and arrays become lists)."""
    try:
        return json.loads(json.dumps(value, default=_card_json_default))
    except (TypeError, ValueError) as err:
        raise TypeError(
            f"save_model: card entry {key}={value!r} is not plain data (str, "
            "number, bool, None, list, dict); give it as such."
        ) from err


def _card_json_default(value: Any) -> Any:
    """The package's numpy encoder, and paths as strings (a card names files)."""
    if isinstance(value, Path):
        return str(value)
    return json_default(value)


def _model_to_save(model: Any) -> Any:
    """A search is saved as its best estimator; an unfitted model is refused."""
    from sklearn.utils.validation import check_is_fitted

    if hasattr(model, "cv_results_") and hasattr(model, "refit"):
        best = getattr(model, "best_estimator_", None)
        if best is None:
            raise ValueError(
                f"save_model got a {type(model).__name__} fitted with refit=False: it "
                "has no best_estimator_ to save; fit it with refit=True, or fit the "
                "model with search.best_params_ and save that."
            )
        return best
    try:
        check_is_fitted(model)
    except TypeError as err:
        raise TypeError(
            f"save_model takes a fitted scikit-learn estimator, got "
            f"{type(model).__name__!r}."
        ) from err
    return model


def _default_card(model: Any) -> dict[str, Any]:
    card: dict[str, Any] = {}
    names = getattr(model, "feature_names_in_", None)
    if names is not None:
        card["feature_names"] = [str(n) for n in names]
    n_in = getattr(model, "n_features_in_", None)
    if n_in is not None:
        card["n_features_in"] = int(n_in)
    from ._meta import is_sequence_model

    card["sequence_model"] = bool(is_sequence_model(model))
    card.update(_inputs(model, card.get("feature_names"), n_in))
    return card


def _inputs(model: Any, names: Any, n_in: Any) -> dict[str, Any]:
    """What the model takes: the glove's quaternions (it starts with JointAngles)
    or the hand model's joint angles; nothing when it cannot be told."""
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.pipeline import Pipeline

    from ..hand import default_hand_model
    from ..preprocessing import JointAngles

    first = model
    while True:
        if isinstance(first, TransformedTargetRegressor):
            first = getattr(first, "regressor_", first.regressor)
        elif isinstance(first, Pipeline):
            first = first.steps[0][1]
        else:
            break
    if isinstance(first, JointAngles):
        hand = getattr(first, "hand_model_", None) or default_hand_model()
        return {"representation": "quaternions", "hand_model": hand.name}
    hand = default_hand_model()
    if list(names or ()) == list(hand.joint_names) or (
        names is None and n_in == hand.n_joints
    ):
        return {"representation": "joint_angles", "hand_model": hand.name}
    return {}


def _describe(model: Any) -> str:
    """``SessionTargetRegressor(Pipeline(scale, model=DFNNRegressor))``-like text."""
    from ._meta import final_estimator

    final = final_estimator(model)
    if final is model:
        return type(model).__name__
    return f"{type(model).__name__} of {type(final).__name__}"


def save_model(
    model: Any, path: str | os.PathLike, *, overwrite: bool = False, **card: Any
) -> Path:
    """Write a fitted model and its model card to one file, loadable without pickle.

    Parameters
    ----------
    model : fitted estimator
        Any fitted estimator handtool makes or scikit-learn has: a Pipeline,
        a :func:`~handtool.estimators.make_study_pipeline` model, a
        DFNN/LSTM, a baseline. A fitted search (``GridSearchCV`` and friends)
        is saved as its ``best_estimator_``.
    path : str or path-like
        The file to write (conventionally ``*.handtool``); its folder is
        created. The file is written whole or not at all.
    overwrite : bool, default=False
        Replace an existing file; without it an existing file is an error.
    **card
        The model card, plain JSON data: ``feature_names`` (default: the
        model's ``feature_names_in_``), ``representation``
        (``"joint_angles"`` or ``"quaternions"``), ``hand_model`` (its
        name), ``target_names``, ``target_units``, ``train_sessions``,
        ``scores`` (held-out scores, e.g. ``{"rmse": {...}, "r2": {...}}``),
        ``notes`` (free text), and any other key you like. Versions
        (handtool, scikit-learn, torch, numpy, Python), the model's class
        and the creation time are added.

    Returns
    -------
    path : Path

    Raises
    ------
    FileExistsError
        The file exists and ``overwrite`` is False.

    See Also
    --------
    load_model : Read the model back.
    read_model_card : Read only its model card.

    Examples
    --------
    >>> import numpy as np, os, tempfile
    >>> from sklearn.linear_model import Ridge
    >>> from handtool.estimators import load_model, read_model_card, save_model
    >>> X = np.random.default_rng(0).normal(size=(30, 3)); y = X @ [1.0, 2.0, 3.0]
    >>> model = Ridge().fit(X, y)
    >>> path = save_model(model, os.path.join(tempfile.mkdtemp(), "ridge.handtool"),
    ...                   target_names=["y"], notes="a first try")
    >>> bool(np.allclose(load_model(path).predict(X), model.predict(X)))
    True
    >>> read_model_card(path)["notes"]
    'a first try'
    """
    import skops.io as sio

    model = _model_to_save(model)
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(
            f"save_model: {str(p)!r} is a folder; give a file name."
        )
    if p.exists() and not overwrite:
        raise FileExistsError(
            f"save_model: {str(p)!r} exists; pass overwrite=True to replace it."
        )
    full = _default_card(model)
    for key, value in card.items():
        full[key] = _plain(value, key)
    full.update(
        {
            "model_class": _describe(model),
            "versions": _versions(),
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
    )
    blob = sio.dumps(model)
    manifest = {"format": _FORMAT, "format_version": FORMAT_VERSION, "card": full}
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.partial")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(_CARD, json.dumps(manifest, indent=2) + "\n")
            zf.writestr(_MODEL, blob)
        if overwrite:
            os.replace(tmp, p)
        else:
            try:
                os.link(tmp, p)  # fails if p appeared meanwhile: never replace
            except FileExistsError:
                raise
            except OSError:  # a file system without hard links
                if p.exists():
                    raise FileExistsError(
                        f"save_model: {str(p)!r} exists; pass overwrite=True to "
                        "replace it."
                    ) from None
                os.replace(tmp, p)
            else:
                os.unlink(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def _is_model_file(p: Path) -> bool:
    if not zipfile.is_zipfile(p):
        return False
    with zipfile.ZipFile(p) as zf:
        return _CARD in zf.namelist()


def _not_model(p: Path, why: str) -> ModelFileError:
    def text(write: str, trust: str) -> str:
        return (
            f"{str(p)!r} is not a handtool model file ({why}); write one with "
            f"{write}. A pickle or joblib file from an older handtool loads only if "
            f"you trust it, with {trust}."
        )

    return ModelFileError(
        text("handtool.save_model(model, path)", "load_model(path, trusted=True)"),
        text("'handtool train -o FILE'", "--trust-pickle"),
    )


def _manifest(p: Path) -> dict[str, Any]:
    if not p.exists():
        raise FileNotFoundError(
            f"model file {str(p)!r}: no such file; write one with 'handtool train "
            "-o FILE' or handtool.save_model."
        )
    if p.is_dir():
        raise _not_model(p, "it is a folder")
    if not _is_model_file(p):
        raise _not_model(p, "not a zip archive with a model card")
    with zipfile.ZipFile(p) as zf:
        try:
            manifest = json.loads(zf.read(_CARD))
        except (ValueError, UnicodeDecodeError) as err:
            raise _not_model(p, f"its {_CARD} is not JSON: {err}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != _FORMAT:
        raise _not_model(p, f"its {_CARD} is not a handtool model card")
    version = manifest.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise _not_model(p, f"format version {version!r} is not one handtool wrote")
    if version > FORMAT_VERSION:
        written = manifest.get("card", {}).get("versions", {}).get("handtool", "?")
        from .. import __version__

        raise ModelFileError(
            f"{str(p)!r} is a model file of format version {version}, written by "
            f"handtool {written}; this handtool ({__version__}) reads format "
            f"{FORMAT_VERSION} and older. Upgrade handtool to load it "
            "(pip install --upgrade handtool)."
        )
    return manifest


def read_model_card(path: str | os.PathLike) -> dict[str, Any]:
    """The model card of a model file, without loading the model.

    Parameters
    ----------
    path : str or path-like
        A file written by :func:`save_model`.

    Returns
    -------
    card : dict
        Plain JSON data: what :func:`save_model` was given, plus
        ``versions``, ``model_class``, ``created`` and ``format_version``.

    Examples
    --------
    See :func:`save_model`.
    """
    manifest = _manifest(Path(path))
    return {**manifest.get("card", {}), "format_version": manifest["format_version"]}


def load_model(
    path: str | os.PathLike,
    *,
    trusted: bool | Sequence[str] = False,
    return_card: bool = False,
) -> Any:
    """Load a model written by :func:`save_model`; nothing in the file is run.

    The estimator is rebuilt by :mod:`skops.io` from types on an allow-list
    (handtool's, scikit-learn's and numpy's); a file that names any other
    type is refused, with the type's name, before anything is built. A
    model trained on a GPU loads on a CPU.

    Parameters
    ----------
    path : str or path-like
    trusted : bool or sequence of str, default=False
        Further type names to allow (e.g. ``["xgboost.sklearn.XGBRegressor"]``),
        or True to allow every type, and to load a pickle or joblib file
        from an older handtool (which can run any code: only for a file
        whose origin you trust; a :class:`PickleLoadWarning` says so).
    return_card : bool, default=False
        Also return the model card (:func:`read_model_card`; for an old
        pickle, what its file held).

    Returns
    -------
    model : fitted estimator
    card : dict
        Only with ``return_card=True``.

    Raises
    ------
    UntrustedModelError
        The file names types outside the allow-list.
    ModelFileError
        The file is not a model file (a pickle without ``trusted=True``), or
        is from a newer handtool.

    Examples
    --------
    See :func:`save_model`.
    """
    p = Path(path)
    if p.is_file() and not _is_model_file(p) and trusted is True:
        model, card = _load_pickle(p)
    else:
        card = read_model_card(p)
        model = _load_skops(p, trusted)
    return (model, card) if return_card else model


def _load_skops(p: Path, trusted: bool | Sequence[str]) -> Any:
    import skops.io as sio

    with zipfile.ZipFile(p) as zf:
        try:
            blob = zf.read(_MODEL)
        except KeyError:
            raise _not_model(p, f"it has no {_MODEL}") from None
    try:
        untrusted = sio.get_untrusted_types(data=blob)
    except (zipfile.BadZipFile, KeyError, ValueError, TypeError) as err:
        raise _not_model(
            p, f"its model does not read: {type(err).__name__}: {err}"
        ) from None
    extra = [] if isinstance(trusted, bool) else [str(t) for t in trusted]
    refused = [
        t
        for t in untrusted
        if not is_trusted_type(t) and t not in extra and trusted is not True
    ]
    if refused:

        def text(how: str) -> str:
            return (
                f"{str(p)!r} holds {'a type' if len(refused) == 1 else 'types'} "
                "outside handtool's allow-list (the estimators and value classes of "
                f"{', '.join(TRUSTED_PACKAGES)}; numpy's arrays and scalars): "
                f"{', '.join(refused)}. Loading builds these types, so allow them "
                f"only if you trust the file: {how}."
            )

        raise UntrustedModelError(
            text(f"load_model(path, trusted={refused!r})"),
            text(" ".join(f"--trust-type {t}" for t in refused)),
            refused,
        )
    model = sio.loads(blob, trusted=list(untrusted))
    try:
        check_loaded_trees(model, "its model")
    except ValueError as err:
        raise _not_model(p, str(err)) from None
    return model


def _load_pickle(p: Path) -> tuple[Any, dict[str, Any]]:
    """An old pickle/joblib model, with the user's explicit say-so."""
    import joblib

    def text(said: str, resave: str) -> str:
        return (
            f"loading {str(p)!r} as a pickle ({said}): a pickle can run any code "
            f"while it loads. Re-save it with {resave} to get a file that loads "
            "safely."
        )

    warning = PickleLoadWarning(text("trusted=True", "handtool.save_model"))
    warning.cli_message = text(
        "--trust-pickle", "'handtool model convert OLD NEW --trust-pickle'"
    )
    warnings.warn(warning, stacklevel=3)
    try:
        data = joblib.load(p)
    except Exception as err:  # a pickle of anything fails in any way
        reason = " ".join(f"{type(err).__name__}: {err}".split())
        raise ModelFileError(
            f"{str(p)!r} is neither a handtool model file nor a pickle or joblib file "
            f"that loads ({reason[:200]})."
        ) from err
    if isinstance(data, dict) and data.get("format") == "handtool.model/1":
        meta = dict(data.get("meta", {}))
        if "input" in meta:
            meta.setdefault("representation", meta.pop("input"))
        return data["model"], meta
    if not hasattr(data, "predict"):
        raise ModelFileError(
            f"{str(p)!r} unpickles to a {type(data).__name__}, not a model (no predict)."
        )
    return data, {}
