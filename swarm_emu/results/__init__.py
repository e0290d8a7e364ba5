"""What a run leaves behind, the same for ``sim`` and ``up``.

runfolder   the run folder contract (docs/architecture.md section 5) and its writers
close       closing a run into its folder: trajectory, summary, figures, JUnit, the final table
metrics     formation error, convergence, chatter floor, separation, connectivity, expectations
linkstats   link statistics and their figures
plots       the paper's figures for a run
mcapfile    run.mcap: the run for Foxglove (poses, transforms, scene, metrics, link, events, frames)
mcapwriter  the MCAP records written as the mcap package's Writer writes them, at a fraction of its cost
mcapmerge   run.mcap's messages in time order, a window of run time at a time, to the writer in batches
rosbag      a run as a rosbag2 (nav_msgs/Odometry, tf2_msgs/TFMessage) for ROS 2 users
commands    `swarm-emu export RUN [--mcap] [--rosbag2]`: a folder as run.mcap or a rosbag2
faults      each fault judged: recovery, peak error, drift, its expectations and its figure
report      the summary as people read it
junit       expectations as JUnit XML
progress    progress and status lines on long runs
interrupt   Ctrl-C and SIGTERM turned into a clean stop, so the folder is still written
"""
