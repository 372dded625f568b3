"""The LSTM compensator under its historical import path.

The compensator (normalisation, hold, zero offset, gain) is
:mod:`lstmac.controllers.compensator`; the LSTM network is
:mod:`lstmac.controllers.networks.lstm`.
"""

from lstmac.controllers.compensator import RATE_FLAG_SCALE, Compensator, LSTMCompensator
from lstmac.controllers.networks.lstm import (
    LSTMNet,
    lstm_sequence,
    numpy_lstm_reference,
    to_torch_state_dict,
)

__all__ = [
    "Compensator",
    "LSTMCompensator",
    "LSTMNet",
    "RATE_FLAG_SCALE",
    "lstm_sequence",
    "numpy_lstm_reference",
    "to_torch_state_dict",
]
