"""fmocap_jax: FrankMocap (whole-body SMPL-X motion capture) as pure JAX functions.

The public API; every name here is re-exported from its module. Single examples in, single
results out: batch with `jax.vmap(fn, in_axes=(None, 0))`.
"""

from .body_model import SmplxModel as SmplxModel
from .body_model import SmplxOutput as SmplxOutput
from .body_model import SmplxParams as SmplxParams
from .body_model import build_smplx_model as build_smplx_model
from .body_model import hand_pose_from_pca as hand_pose_from_pca
from .body_model import load_smplx as load_smplx
from .body_model import smplx_forward as smplx_forward
from .body_model import smplx_joints as smplx_joints
from .errors import FmocapError as FmocapError
from .errors import ModelFileError as ModelFileError
from .errors import UnsafePickleError as UnsafePickleError
from .rotation import axis_angle_to_matrix as axis_angle_to_matrix
from .rotation import matrix_to_axis_angle as matrix_to_axis_angle
from .rotation import matrix_to_rot6d as matrix_to_rot6d
from .rotation import rot6d_to_matrix as rot6d_to_matrix
from .synthetic import default_model_path as default_model_path
from .synthetic import write_synthetic_smplx as write_synthetic_smplx
