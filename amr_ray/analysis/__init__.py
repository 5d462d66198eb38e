"""Pure statistics and evaluation planning: no Ray, no file I/O."""
