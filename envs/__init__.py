from envs import ur5  # noqa: F401,E402  (registers ur5_reach / ur5_grasp; brax is imported only when one is made)
