"""actionbind: object-factored world models that bind actions to objects.

A reimplementation of "Binding Actions to Objects in World Models" (Biza, Platt, van de Meent, Wong,
Kipf, ICLR 2022 OSC workshop): C-SWM with soft and hard action attention, its environments, datasets,
training and evaluation.
"""

__version__ = "0.1.0"
