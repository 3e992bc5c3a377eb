"""The built-in simulator: textured worlds, camera renderer, vehicle model, lockstep loop, and
the rendered camera that lets the daemon fly a world (``camera.source = "sim:WORLD"``)."""
