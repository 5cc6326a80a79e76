"""Evaluation of the hand benchmarks (paper section 4.3: STB, RHD, MPII+NZSL, FreiHAND): metrics on numpy results."""

from .metrics import ALIGNMENTS as ALIGNMENTS
from .metrics import align as align
from .metrics import align_root_scale_hand3d as align_root_scale_hand3d
from .metrics import align_root_scale_minimal_hand as align_root_scale_minimal_hand
from .metrics import aligned_vertices as aligned_vertices
from .metrics import apply_similarity as apply_similarity
from .metrics import auc_pck as auc_pck
from .metrics import auc_pck_hand3d_slice as auc_pck_hand3d_slice
from .metrics import end_point_errors as end_point_errors
from .metrics import evaluate_keypoints as evaluate_keypoints
from .metrics import f_score as f_score
from .metrics import freihand_benchmark as freihand_benchmark
from .metrics import hand_benchmark_2d as hand_benchmark_2d
from .metrics import hand_benchmark_3d as hand_benchmark_3d
from .metrics import keypoint_errors as keypoint_errors
from .metrics import no_alignment as no_alignment
from .metrics import pa_mpjpe as pa_mpjpe
from .metrics import pa_mpvpe as pa_mpvpe
from .metrics import pck_curve as pck_curve
from .metrics import precision_recall as precision_recall
from .metrics import procrustes_align as procrustes_align
from .metrics import procrustes_transform as procrustes_transform
from .metrics import RHD_ORDER as RHD_ORDER
