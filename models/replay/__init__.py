"""Replaying recorded episodes in Gymnasium itself."""
