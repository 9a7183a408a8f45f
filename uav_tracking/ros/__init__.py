"""rclpy adapters: nodes that convert messages and call the ROS-free core.

Nodes: :mod:`.uav_node`, :mod:`.vehicle_sim`, :mod:`.target_sim`, :mod:`.radar_node`, :mod:`.orchestrator`.
Shared pieces: QoS profiles (:mod:`.qos`), topic names (:mod:`.topics`), message conversions
(:mod:`.convert`), typed parameters (:mod:`.params`), bags (:mod:`.bag`).
"""
