# The A-RPN (FSOD, CVPR 2020) baseline: the same code with SCS, GLR and PRE switched off.
base: airdet_r101
name: arpn_r101
model: {scs: false, glr: false, pre: false}
