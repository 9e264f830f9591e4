"""Named tolerances; each says why it is that size."""

#: Closed-form geometry in float64: a few ulps of metre-scale quantities, with headroom for the
#: trigonometric chain (about 20 operations).
GEOMETRY_REL = 1e-12
#: The DESIGN.md worked examples are printed to 6 decimals (of mm or deg).
TABLE_MM = 1e-6
TABLE_DEG = 1e-6
#: Pixel agreement of two exact float64 projection paths (GL matrix vs K[R|t]).
PIXEL_F64 = 1e-9
