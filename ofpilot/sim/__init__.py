"""The built-in simulator: textured worlds, camera renderer, vehicle model, lockstep loop."""
