"""Campaigns of rollouts: sweeps, the wind classes of `bench gusts`, the reproduction report."""
