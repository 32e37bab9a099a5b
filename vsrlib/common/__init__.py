"""What both sides know: the head's geometry and motors, the datasheet optics, rigid
transforms, shared argument checks, and atomic file writing.

The real system knew these too (they are the hardware's specification, not the scene),
so the observer and the world both import them; this package imports neither side.
"""
