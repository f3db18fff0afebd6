# The A-RPN baseline on Lite0, trained exactly like configs/synthetic_airdet_lite0.yaml (same data, seed, schedule
# and iterations); only SCS, GLR and PRE are switched off.
base: synthetic_airdet_lite0.yaml
name: arpn_lite0
model: {scs: false, glr: false, pre: false}
train:
  output_dir: outputs/synthetic_arpn_lite0
