"""SGS-SLAM-style isotropic semantic Gaussian Splatting backbone for OctoSplat."""
