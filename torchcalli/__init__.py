"""torchcalli: robot Chinese calligraphy with a differentiable dynamic brush (Wang et al., IROS 2020)."""

from torchcalli.canvas import Canvas
from torchcalli.chars import Character, embedded_characters, load_character
from torchcalli.errors import TorchcalliError

__all__ = ["Canvas", "Character", "TorchcalliError", "embedded_characters", "load_character"]
__version__ = "0.1.0"
