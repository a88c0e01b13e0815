"""Control-loop use of the IK: one QP step per control tick for the floating-base lower body."""
