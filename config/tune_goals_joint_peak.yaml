# `flexbalance tune SCHEME --goals config/tune_goals_joint_peak.yaml`: the default goals and a
# hard goal on the worst first |G_d| peak over the box's plants (SPEC §6): no worse than the
# hand preset's worst first peak over report §5's one-at-a-time variants + 1 dB (the tuner
# computes that reference per scheme; `limit` is the offset). docs/TUNING.md.
extends: tune_goals.yaml
goals:
  - {name: joint_peak_1, measure: resonance_peak_1_db, over: variants, sense: '<=', limit: 1.0,
     relative_to: hand_preset_corners, scale: 1.0}
