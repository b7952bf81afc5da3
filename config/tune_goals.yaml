# Default goals of `flexbalance tune` (docs/TUNING.md).
# Hard goals are constraints; soft goals are minimised (weighted sum). The SPEC §4 requirements
# are referenced by name: their sense and limit are stated only in
# flexbalance/analysis/requirements.py (REQUIREMENTS). `margin` tightens a hard limit in the
# linear search only (a fraction of |limit|), so that the nonlinear verification keeps it.
goals:
  # --- SPEC §4 requirements, nominal plant ---
  - {requirement: settling_time_s, margin: 0.03}
  - {requirement: overshoot_pct, margin: 0.02}
  - {requirement: impulse_min_deg, margin: 0.02}
  - {requirement: impulse_max_deg, margin: 0.01}
  - {requirement: bandwidth_hz, margin: 0.01}
  # --- robustness: every plant of the set (nominal + variants) ---
  # `stable` also over the plants of the box scaled to the parametric-margin goal that the
  # robust tuner's box check adds (over: margin_box); the disk margin on the ±20 % box only.
  - {name: stable, measure: spectral_radius, over: margin_box, sense: '<', limit: 1.0}
  - {name: disk_margin, measure: disk_margin, over: variants, sense: '>=', limit: 0.3}
  # --- vibration: worst |G_d| peak near each structural mode over the plants ---
  - {name: worst_peak_1, measure: resonance_peak_1_db, over: variants, minimize: true, weight: 1.0}
  - {name: worst_peak_2, measure: resonance_peak_2_db, over: variants, minimize: true, weight: 0.3}
  - {name: worst_peak_3, measure: resonance_peak_3_db, over: variants, minimize: true, weight: 0.3}
