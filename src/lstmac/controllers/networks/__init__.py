"""Recurrent networks that the compensator runs (strategies): the LSTM and a GRU.

``NETWORKS`` maps a network kind (recorded in model folders) to its class.
"""

from lstmac.controllers.networks._base import RecurrentNetwork
from lstmac.controllers.networks.gru import GRUNet
from lstmac.controllers.networks.lstm import LSTMNet, numpy_lstm_reference, to_torch_state_dict

NETWORKS: dict[str, type[RecurrentNetwork]] = {"lstm": LSTMNet, "gru": GRUNet}

__all__ = ["GRUNet", "LSTMNet", "NETWORKS", "RecurrentNetwork", "numpy_lstm_reference", "to_torch_state_dict"]
