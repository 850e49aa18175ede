"""The paper's automatic-transmission models: gear sets, clutch and brake constraints, the detailed
and reduced powertrains, the driving event's inputs.

May import: twin.model.
"""
