"""Sensor models: pure functions of a :class:`world_sim.scene.Scene`, a spec and an rng.

* laser.py: ``simulate_scan(laser_pose_in_map, scene, LaserSpec(), rng) -> float32 ranges``
* camera.py: ``render_camera(camera_pose_in_map, scene, CameraSpec(), rng) -> HxWx3 BGR`` and
  ``intrinsics(spec) -> (fx, fy, cx, cy)``
* encoders.py: ``step_encoders(state, d_left_rad, d_right_rad, EncoderSpec(), rng)`` and the
  UMBmark systematic error model ``body_twist``.

None of them imports zenoh or pymunk.
"""
