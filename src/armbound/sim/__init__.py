"""The plant and the simulation: Pinocchio's model of the robot (:mod:`.plant`), the robots of
example-robot-data (:mod:`.robots`), the URDF and mesh checks, the engines (RK45 kernels, RODAS4,
scipy), the simulation loop with its envelope, the gain and rate rules, inverse kinematics, the
trajectory references and the sampled-data controller for real loops."""
