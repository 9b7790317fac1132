"""A P position controller in Python, as the rig's controller (`launch/python-controller.toml`).

The reference is the default rig's sine, 20 mm at 2 Hz; the gain is in A/m.
"""

import math

import eha_rig

TS = 200e-6


class P(eha_rig.Controller):
    def __init__(self, gain=2.0, amplitude=0.02, frequency=2.0):
        self.gain, self.amplitude, self.frequency = gain, amplitude, frequency

    def step(self, s):
        x_d = self.amplitude * math.sin(2 * math.pi * self.frequency * s.seq * TS)
        return self.gain * (x_d - s.x)


if __name__ == "__main__":
    eha_rig.main(P())
