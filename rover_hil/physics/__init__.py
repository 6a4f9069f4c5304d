"""Pure physics: kinematics, slips, terramechanics, loads. No I/O, no clocks."""
