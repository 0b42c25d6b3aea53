"""The simulator: RGB-D camera, planar LIDAR and wheel odometry in a site, rendered with
``open3d.t.geometry.RaycastingScene`` and shaded in numpy (see docs/architecture.md).

Modules, one concept each:

- ``meshes``        class templates of recognisable shape for every object class
- ``palette``       reference albedo per colour name, per-instance jitter
- ``scene``         a ray-castable scene with per-triangle shading tables
- ``shading``       Lambert + ambient + fill light, procedural textures, sensor noise
- ``rays``          camera and LIDAR ray bundles
- ``training_data`` randomised scenes for training the detector
"""
