"""The paper's model: parameters, references, vehicle (1)-(2) and the control hierarchy (10)-(27).

``params`` (pytrees, canonical names, presets, rules) → ``references`` (ζ_d, ψ_d) → ``vec3``
(3-vectors as scalar triples) → ``vehicle`` (1)-(2) → ``position`` (10)-(15) → ``dsc`` (18)-(22)
→ ``attitude`` (23)-(27) → ``closed_loop`` (the closed-loop vector field).  Nothing here imports
from the folders above it (``analysis``, ``sim``, ``study``, ``cli``).
"""
