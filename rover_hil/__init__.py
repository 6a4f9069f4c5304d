"""rover-hil: slope traversal controls (Ishigami, Nagatani, Yoshida 2009) as a HIL bridge."""

__version__ = "0.1.0"
