"""The paper's own experiments (``tldr-gym paper``, ``fewshot``, ``identify --system``, ``train
--system``) on the closed-form systems: few-shot error versus shots, and parameter identification
(Section 4). :mod:`~tldr_gym.paper.experiments` holds them; they use the learners
(:mod:`tldr_gym.meta`) and the physics alone, no env.
"""
