name: spoof-signing
description: >
  The spoofing experiment of spoof-replay.yaml over seeds, with and without signing, in real time (the
  adversaries are processes on the vehicles' UDP ports, at the rates of the wall clock).  Unsigned, vehicles
  1 and 2 believe a forged vehicle 3 10 m north and the swarm follows it (its expectations fail); signed
  with the campaign's own key ("{campaign_key}": made once, mode 600, under ~/.cache/swarm-emu), every
  forged, replayed and babbled frame is refused and the swarm does not move.  Each point has the host to
  itself.
scenario: ../scenarios/faults/spoof-replay.yaml
mode: realtime
axes:
  signing.key_file: [null, "{campaign_key}"]
seeds: 2
metrics: [faults.spoof-3.drift_m_peak_during, faults.replay-5.drift_m_peak_during, final_formation_error_m,
          deadline_miss_rate, passed]
expect:
  - {name: unsigned-is-fooled, metric: faults.spoof-3.drift_m_peak_during, stat: min, at_least: 1.0,
     where: {signing.key_file: null}}
  - {name: signed-holds, metric: passed, stat: share, at_least: 1.0, where: {signing.key_file: "{campaign_key}"}}
