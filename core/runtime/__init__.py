"""Running work: frame sets over worker processes (resumable), a job in its own process (Blender's), and the bootstrap that loads the package in a fresh process."""
