# The paper's testbed (section 2): one revolute joint driven by an antagonistic pair of
# McKibben muscles over a chain wheel, each muscle on its own pressure control unit, with an
# encoder, pressure and force sensors. Every parameter is the paper's (drivers/params.py).
name: testbed
description: The paper's one-joint testbed for the ISAC Soft Arm.
joints:
  - name: joint
