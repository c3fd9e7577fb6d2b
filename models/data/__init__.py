"""Offline-RL datasets: SAC behaviour policies, D4RL-recipe dataset generation and readers."""
