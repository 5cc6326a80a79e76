"""fmocap_jax: FrankMocap (whole-body SMPL-X motion capture) as pure JAX functions.

The public API; every name here is re-exported from its module. Single examples in, single
results out: batch with `jax.vmap(fn, in_axes=(None, 0))`.

Each name is imported from its module on first use (PEP 562), so `import fmocap_jax` (and the
`fmocap` command, which runs one part) loads only the parts it touches: the meshes' trimesh, the
metrics' scipy and the training code's optax stay unloaded until asked for.
"""

import importlib

_PUBLIC = {
    "build_smplx_model": "body.body_model",
    "hand_pose_from_pca": "body.body_model",
    "load_smplx": "body.body_model",
    "smplx_forward": "body.body_model",
    "smplx_joints": "body.body_model",
    "SmplxModel": "body.body_model",
    "SmplxOutput": "body.body_model",
    "SmplxParams": "body.body_model",
    "bvh_joint_positions": "body.bvh",
    "BvhMotion": "body.bvh",
    "read_bvh": "body.bvh",
    "write_bvh": "body.bvh",
    "body_camera_for_crop": "geometry.camera",
    "body_camera_to_image": "geometry.camera",
    "crop_to_image": "geometry.camera",
    "CropInfo": "geometry.camera",
    "hand_camera_to_image": "geometry.camera",
    "image_to_crop": "geometry.camera",
    "project_body_weak_perspective": "geometry.camera",
    "project_hand_weak_perspective": "geometry.camera",
    "weak_perspective_to_translation": "geometry.camera",
    "CheckpointError": "errors",
    "FmocapError": "errors",
    "ModelFileError": "errors",
    "UnsafePickleError": "errors",
    "auc_pck": "evaluation",
    "end_point_errors": "evaluation",
    "f_score": "evaluation",
    "freihand_benchmark": "evaluation",
    "hand_benchmark_2d": "evaluation",
    "hand_benchmark_3d": "evaluation",
    "pa_mpjpe": "evaluation",
    "pa_mpvpe": "evaluation",
    "pck_curve": "evaluation",
    "procrustes_align": "evaluation",
    "hand_forward": "body.hand_model",
    "hand_joints": "body.hand_model",
    "hand_params_from_vector": "body.hand_model",
    "hand_params_to_vector": "body.hand_model",
    "HandModel": "body.hand_model",
    "HandOutput": "body.hand_model",
    "HandParams": "body.hand_model",
    "load_hand_info": "body.hand_model",
    "make_hand_model": "body.hand_model",
    "mirror_hand_params": "body.hand_model",
    "copy_and_paste": "integration",
    "exemplar_fine_tune": "integration",
    "ExemplarConfig": "integration",
    "fit_whole_body": "integration",
    "fit_whole_body_frames": "integration",
    "FitConfig": "integration",
    "FitResult": "integration",
    "FitWeights": "integration",
    "HAND_ORDER": "integration",
    "KeypointObservation": "integration",
    "KeypointSet": "integration",
    "LM_STEPS": "integration",
    "MEDIAPIPE_HOLISTIC": "integration",
    "OPENPOSE_BODY25_HANDS": "integration",
    "optimize_integration": "integration",
    "PAPER_SMOOTHING_KERNEL": "integration",
    "smooth_axis_angles": "integration",
    "smooth_rotations": "integration",
    "smooth_sequence": "integration",
    "smooth_whole_body": "integration",
    "synthetic_clip": "integration",
    "WholeBody": "integration",
    "wrist_global_to_local": "integration",
    "wrist_local_to_global": "integration",
    "write_mesh": "files.mesh_export",
    "Detection": "pipeline",
    "link_tracks": "pipeline",
    "MediaPipeDetector": "pipeline",
    "NetworkRegressors": "pipeline",
    "OpenPoseFolder": "pipeline",
    "read_openpose_frame": "pipeline",
    "run_pipeline": "pipeline",
    "RunOptions": "pipeline",
    "RunReport": "pipeline",
    "SimulatedRegressors": "pipeline",
    "Tracker": "pipeline",
    "write_openpose_frame": "pipeline",
    "body_crop": "regressors.preprocess",
    "hand_crop": "regressors.preprocess",
    "unflip_left_hand_output": "regressors.preprocess",
    "body_prediction_joints_image": "regressors.outputs",
    "body_prediction_to_smplx": "regressors.outputs",
    "BodyPrediction": "regressors.outputs",
    "hand_prediction_from_vector": "regressors.outputs",
    "hand_prediction_geometry": "regressors.outputs",
    "HandGeometry": "regressors.outputs",
    "HandPrediction": "regressors.outputs",
    "body_regressor": "regressors.frankmocap",
    "BodyRegressor": "regressors.frankmocap",
    "hand_regressor": "regressors.frankmocap",
    "HandRegressor": "regressors.frankmocap",
    "init_body_regressor": "regressors.frankmocap",
    "init_hand_regressor": "regressors.frankmocap",
    "load_frankmocap_body": "regressors.frankmocap",
    "load_frankmocap_hand": "regressors.frankmocap",
    "save_regressor": "regressors.frankmocap",
    "render_mesh": "geometry.render",
    "render_views": "geometry.render",
    "axis_angle_to_matrix": "geometry.rotation",
    "matrix_to_axis_angle": "geometry.rotation",
    "matrix_to_rot6d": "geometry.rotation",
    "perturb_rotations": "geometry.rotation",
    "rot6d_to_matrix": "geometry.rotation",
    "default_model_path": "body.synthetic",
    "write_synthetic_smplx": "body.synthetic",
    "load_torch_checkpoint": "files.torch_checkpoint",
    "body_loss": "training",
    "BodyTrainConfig": "training",
    "hand_loss": "training",
    "HandLossWeights": "training",
    "HandSample": "training",
    "HandTrainConfig": "training",
    "make_train_step": "training",
    "train_body": "training",
    "train_hand": "training",
}
"""Public name -> the module (relative to this package) that defines it."""

__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
