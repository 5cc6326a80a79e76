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
from .camera import CropInfo as CropInfo
from .camera import body_camera_to_image as body_camera_to_image
from .camera import crop_to_image as crop_to_image
from .camera import hand_camera_to_image as hand_camera_to_image
from .camera import image_to_crop as image_to_crop
from .camera import project_body_weak_perspective as project_body_weak_perspective
from .camera import project_hand_weak_perspective as project_hand_weak_perspective
from .camera import weak_perspective_to_translation as weak_perspective_to_translation
from .errors import CheckpointError as CheckpointError
from .errors import FmocapError as FmocapError
from .errors import ModelFileError as ModelFileError
from .errors import UnsafePickleError as UnsafePickleError
from .hand_model import HandModel as HandModel
from .hand_model import HandOutput as HandOutput
from .hand_model import HandParams as HandParams
from .hand_model import hand_forward as hand_forward
from .hand_model import hand_joints as hand_joints
from .hand_model import hand_params_from_vector as hand_params_from_vector
from .hand_model import hand_params_to_vector as hand_params_to_vector
from .hand_model import load_hand_info as load_hand_info
from .hand_model import make_hand_model as make_hand_model
from .hand_model import mirror_hand_params as mirror_hand_params
from .mesh_export import write_mesh as write_mesh
from .preprocess import body_crop as body_crop
from .preprocess import hand_crop as hand_crop
from .preprocess import unflip_left_hand_output as unflip_left_hand_output
from .regressor_outputs import BodyPrediction as BodyPrediction
from .regressor_outputs import HandGeometry as HandGeometry
from .regressor_outputs import HandPrediction as HandPrediction
from .regressor_outputs import body_prediction_joints_image as body_prediction_joints_image
from .regressor_outputs import body_prediction_to_smplx as body_prediction_to_smplx
from .regressor_outputs import hand_prediction_from_vector as hand_prediction_from_vector
from .regressor_outputs import hand_prediction_geometry as hand_prediction_geometry
from .regressors import BodyRegressor as BodyRegressor
from .regressors import HandRegressor as HandRegressor
from .regressors import body_regressor as body_regressor
from .regressors import hand_regressor as hand_regressor
from .regressors import load_frankmocap_body as load_frankmocap_body
from .regressors import load_frankmocap_hand as load_frankmocap_hand
from .regressors import save_regressor as save_regressor
from .render import render_mesh as render_mesh
from .render import render_views as render_views
from .rotation import axis_angle_to_matrix as axis_angle_to_matrix
from .rotation import matrix_to_axis_angle as matrix_to_axis_angle
from .rotation import matrix_to_rot6d as matrix_to_rot6d
from .rotation import rot6d_to_matrix as rot6d_to_matrix
from .synthetic import default_model_path as default_model_path
from .synthetic import write_synthetic_smplx as write_synthetic_smplx
from .torch_checkpoint import load_torch_checkpoint as load_torch_checkpoint
