"""meshsmooth: smoothing and quality reports for quadrilateral and hexahedral meshes."""

__version__ = "0.1.0"
