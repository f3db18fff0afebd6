# The A-RPN baseline on the Lite0 backbone, same widths as airdet_lite0, SCS / GLR / PRE off.
base: airdet_lite0
name: arpn_lite0
model: {scs: false, glr: false, pre: false}
