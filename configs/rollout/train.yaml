# marl-train's rollouts, in the per-iteration evaluation (the improvement step's samples and
# significance: trainer.improve_samples, trainer.improve_significance): the settings of
# rollout/default.yaml but 8 Monte Carlo samples, 10 stages of the base policy after the first,
# then the terminal cost J~_k (Sections II-F, IV-F); an agent departs from its base control (in
# autonomous rollout with the learned signaling policy: from its signaling control) only when
# its gain exceeds two standard errors.
defaults:
  - default
  - _self_

samples: 8
truncation: 10
significance: 2.0
fallback: signal
