# A point in 2D image space, in pixels.
float64 x
float64 y
