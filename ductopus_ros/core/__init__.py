"""All computation of ductopus_ros, without ROS: math, physics, protocols and file formats.

Nothing under ``core/`` imports ``rclpy`` or any ROS-side module of the package
(``ductopus_ros.nodes``, ``tools``, ``bench``, ``names``, ``node_util``, ``lean_executor``).
One subpackage per concept; the module a node wraps carries the node's name
(``nodes/slot_manager.py`` <-> ``core/payload/slot_manager.py`` <-> ``config/slot_manager.yaml``).

Import direction between the subpackages (``test/test_layout.py`` enforces it):

* ``util``       imports no other subpackage
* ``allocation``, ``mocap``, ``mavlink``, ``payload``, ``recording``   import only ``util``
* ``control``    imports ``util`` and ``allocation`` (the controller owns an allocator for its
  torque limits and lag model)
* ``sim``, ``offline``   may import every other subpackage
"""
