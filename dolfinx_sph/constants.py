"""Named physical constants with their sources (SI units).

Other modules import constants from here instead of writing literals, so that every number
that enters the physics is named once and carries its source.
"""

#: Room (reference) temperature, K: 20 degC, the standard reference temperature of ISO 1.
#: Used as the initial temperature of material points and as Johnson-Cook's T_room when a
#: material does not give its own.
ROOM_TEMPERATURE = 293.15

#: Taylor-Quinney coefficient: fraction of plastic work converted to heat. Taylor & Quinney,
#: "The latent energy remaining in a metal after cold working", Proc. R. Soc. Lond. A 143
#: (1934) 307-326, measured about 0.9 for metals; 0.9 is the value used with Johnson-Cook.
TAYLOR_QUINNEY = 0.9

#: Johnson-Cook reference plastic strain rate, 1/s (Johnson & Cook 1983).
JC_REFERENCE_STRAIN_RATE = 1.0
