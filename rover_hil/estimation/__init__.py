"""Pure estimation: pose fusion, slips from encoders, visual odometry."""
