"""The regression modules (paper sections 3.2 and 3.3): FrankMocap's hand module M_H and SPIN's body module
M_B (`frankmocap`, on hand-written ResNet-50s in `resnet`), their input crops (`preprocess`) and their outputs
as hand geometry and SMPL-X parameters (`outputs`)."""
