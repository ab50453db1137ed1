# Two uncoupled joints: the first exactly the paper's testbed joint, the second a heavier
# link on a larger chain wheel with longer, stiffer muscles. Each runs the paper's model alone;
# a rig of many joints, with the one-joint testbed as its first.
name: testbed-pair
description: Two uncoupled joints, the paper's testbed joint and a heavier one.
joints:
  - name: first
  - name: second
    plant:
      A: -30000.0    # N/m, eq. 3: stiffer muscles
      B: 210.0       # N/(kg/cm²), eq. 3
      r: 0.022       # m, the chain wheel
      l_max: 0.25    # m, longer muscles
      J: 0.02        # kg·m², a heavier link
