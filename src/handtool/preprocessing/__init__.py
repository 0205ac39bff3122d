"""scikit-learn transformers for glove data.

Normalisation, PCA and generic feature selection are scikit-learn's own
(:class:`~sklearn.preprocessing.StandardScaler`, :class:`~sklearn.decomposition.PCA`,
:class:`~sklearn.feature_selection.SelectKBest`); these are the pieces
scikit-learn lacks. A typical pipeline::

    make_pipeline(JointAngles(), StandardScaler(), JointImportanceSelector(k=5), PCA(5), model)
"""

from ._angle_encoder import AngleEncoder
from ._euler import QuaternionToEuler
from ._importance import JointImportanceSelector
from ._joint_angles import JointAngles

__all__ = [
    "AngleEncoder",
    "JointAngles",
    "JointImportanceSelector",
    "QuaternionToEuler",
]
