"""The jitted MAIRL step: rollout through the learned model, buffers, state, the trainer's updates."""
