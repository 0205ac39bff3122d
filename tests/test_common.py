"""sklearn's estimator checks over every public estimator and transformer.

Estimators are found by discovery (every class named in a public
``__all__`` of handtool that derives from ``BaseEstimator``), so a new class
is checked the day it lands. Expected failures are data, each with a reason.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest
from sklearn.base import BaseEstimator
from sklearn.utils.estimator_checks import parametrize_with_checks

import handtool

# Settings that keep the checks fast; they do not change what is checked.
FAST_PARAMS: dict[str, dict] = {
    # Few epochs at a higher learning rate: enough for check_regressors_train's
    # r2 > 0.5 on its 200 rows; the checks fit these nets a hundred times.
    "DFNNRegressor": {"max_epochs": 20, "lr": 1e-2, "n_units": 16},
    # The default sequence_length (64) is longer than sklearn's check data (1-20
    # rows): each check's data are one shorter sequence.
    "LSTMRegressor": {"max_epochs": 40, "lr": 1e-2, "n_units": 8},
}


def _fast_params(name: str) -> dict:
    if name == "ArchitectureSearchCV":
        # A search of one DFNN over two folds: its batched fits under the checks.
        from handtool.estimators import DFNNRegressor

        return {
            "estimator": DFNNRegressor(**FAST_PARAMS["DFNNRegressor"], random_state=0),
            "param_grid": {"n_units": [16]},
            "cv": 2,
        }
    return FAST_PARAMS.get(name, {})


# sklearn's checks feed random data of 1-20 columns. The quaternion
# transformers take blocks of 4 columns that are unit quaternions (JointAngles:
# exactly 4 per sensor of its hand model, 48 by default), so every check whose
# data has another width, or is not unit quaternions, gets the transformer's
# ValueError. tests/test_preprocessing_contract.py runs the same invariants
# (fit returns self, idempotence, pickling, dtypes, NaN errors, n_features_in_,
# subset and sample-order invariance, ...) on valid quaternion data instead.
_QUATERNION_INPUT = (
    "sklearn's check data are not blocks of (w, x, y, z) unit quaternions of the "
    "width this transformer takes; the same property is tested on valid "
    "quaternion data in tests/test_preprocessing_contract.py"
)
_QUATERNION_DATA_CHECKS = (
    "check_dict_unchanged",
    "check_dont_overwrite_parameters",
    "check_dtype_object",
    "check_estimators_dtypes",
    "check_estimators_fit_returns_self",
    "check_estimators_nan_inf",
    "check_estimators_overwrite_params",
    "check_estimators_pickle",
    "check_estimators_pickle(readonly_memmap=True)",
    "check_f_contiguous_array_estimator",
    "check_fit2d_1feature",
    "check_fit2d_1sample",
    "check_fit2d_predict1d",
    "check_fit_check_is_fitted",
    "check_fit_idempotent",
    "check_fit_score_takes_y",
    "check_methods_sample_order_invariance",
    "check_methods_subset_invariance",
    "check_n_features_in",
    "check_n_features_in_after_fitting",
    "check_pipeline_consistency",
    "check_positive_only_tag_during_fit",
    "check_readonly_memmap_input",
    "check_transformer_data_not_an_array",
    "check_transformer_general",
    "check_transformer_general(readonly_memmap=True)",
    "check_transformer_preserve_dtypes",
)

# class name -> {check name: reason}. Every entry is a known, explained
# limitation, not a bug left for later.
EXPECTED_FAILURES: dict[str, dict[str, str]] = {
    "JointAngles": dict.fromkeys(_QUATERNION_DATA_CHECKS, _QUATERNION_INPUT),
    "QuaternionToEuler": dict.fromkeys(_QUATERNION_DATA_CHECKS, _QUATERNION_INPUT),
    # A causal, stateful sequence model: the prediction for a row depends on the
    # rows before it in its session, so predicting rows in another order, or a
    # subset of them, legitimately changes the predictions.
    "LSTMRegressor": dict.fromkeys(
        ("check_methods_sample_order_invariance", "check_methods_subset_invariance"),
        "LSTMRegressor is causal and stateful: a row's prediction depends on the "
        "rows before it in its session, so reordering or subsetting rows changes it",
    ),
}


# class name -> the leading parameters that stay positional, for a drop-in
# replacement of a scikit-learn class whose signature has them so.
POSITIONAL: dict[str, tuple[str, ...]] = {
    # GridSearchCV(estimator, param_grid, *, ...), which it replaces
    "ArchitectureSearchCV": ("estimator", "param_grid"),
}


def discover_estimators() -> list[type[BaseEstimator]]:
    """Every public BaseEstimator subclass exported by a handtool package."""
    found: dict[str, type[BaseEstimator]] = {}
    modules = [handtool]
    for info in pkgutil.walk_packages(handtool.__path__, prefix="handtool."):
        leaf = info.name.rsplit(".", 1)[-1]
        if (
            any(part.startswith("_") for part in info.name.split(".")[1:])
            or leaf == "cli"
        ):
            continue
        modules.append(importlib.import_module(info.name))
    for module in modules:
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            if (
                inspect.isclass(obj)
                and issubclass(obj, BaseEstimator)
                and not inspect.isabstract(obj)
                and obj.__module__.startswith("handtool")
            ):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


ESTIMATOR_CLASSES = discover_estimators()


def _instances():
    for cls in ESTIMATOR_CLASSES:
        yield cls(**_fast_params(cls.__name__))


def _expected_failed_checks(estimator):
    return EXPECTED_FAILURES.get(type(estimator).__name__, {})


def test_discovery_finds_the_transformers():
    names = {cls.__name__ for cls in ESTIMATOR_CLASSES}
    assert {
        "JointAngles",
        "QuaternionToEuler",
        "AngleEncoder",
        "JointImportanceSelector",
    } <= names


def test_expected_failures_name_known_classes():
    names = {cls.__name__ for cls in ESTIMATOR_CLASSES}
    assert set(EXPECTED_FAILURES) <= names
    for checks in EXPECTED_FAILURES.values():
        assert all(reason.strip() for reason in checks.values())


@parametrize_with_checks(
    list(_instances()), expected_failed_checks=_expected_failed_checks
)
def test_sklearn_compatible(estimator, check):
    check(estimator)


@pytest.mark.parametrize("cls", ESTIMATOR_CLASSES, ids=lambda c: c.__name__)
def test_constructor_is_keyword_only(cls):
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    if cls.__name__ in POSITIONAL:
        params = params[len(POSITIONAL[cls.__name__]) :]
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in params), cls
