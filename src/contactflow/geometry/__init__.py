"""Robot and object geometry shared by the backends, extraction and verification: robot
descriptions (URDF/SDF kinematic trees with link meshes, ``description``), object meshes, surface
samples and oriented boxes (``meshes``), and a vectorized z-buffer (``zbuffer``)."""
