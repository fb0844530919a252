"""Run-time logic of the nodes as pure classes (no transport): agent controller, leader reference."""
