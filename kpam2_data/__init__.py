"""kpam2_data: the data model and file formats shared by every kpam2 package.

It imports no other kpam2 package. See ``se3`` for the frame, unit and quaternion conventions.
"""

__version__ = "0.1.0"
