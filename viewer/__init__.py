"""Face rigs and rendering: rig import and evaluation, pyrender rendering (window and offscreen)."""
