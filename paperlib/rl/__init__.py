"""The RL core: environments, networks, DDPG with DIAYN's skills, replay, fusion, checkpoints; imports no other layer."""
