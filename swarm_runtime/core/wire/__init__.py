"""The wire: the messages the processes exchange and the key expressions they go by."""
