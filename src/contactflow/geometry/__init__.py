"""Robot and object geometry shared by the backends, extraction and the simulator: robot
descriptions (URDF/SDF kinematic trees with link meshes, ``description``), object meshes and
oriented boxes (``meshes``), surface samples (``surface``) and a vectorized z-buffer (``zbuffer``)."""
