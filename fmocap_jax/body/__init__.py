"""The body model and its hand submodel (paper section 3.1, eq. 1-4): SMPL-X (`body_model`, read by
`smplx_io`; joint tree in `skeleton`), the hand submodel H (`hand_model`), the embedded synthetic
SMPL-X-format model (`synthetic`), named demo poses (`demo_poses`) and BVH motion of its skeleton (`bvh`)."""
