"""The learned functions: networks, normalizer, policy, critic, discriminator, attention dynamics model."""
