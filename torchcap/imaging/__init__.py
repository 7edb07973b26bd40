"""What a real shoot gives, and silhouettes back from it.

The virtual studio's side (``torchcap render --images``): shaded colour images of the dummy over textured
background plates, with lens blur, sensor noise and the cameras' own distortion (:mod:`.shading`,
:mod:`.plates`, :mod:`.studio`), and a surveyed calibration object with its detected pixels (:mod:`.target`).
The real side (``torchcap masks``): images or videos and background plates read (:mod:`.sources`) and cut into
silhouettes by background subtraction (:mod:`.segment`).
"""
