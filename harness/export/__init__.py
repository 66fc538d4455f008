"""Drives and datasets in the tools people already use (docs/export.md).

* :mod:`harness.export.mcap_export`: ``rvd export DRIVE --format mcap``, one MCAP file of Foxglove's
  well-known protobuf schemas (images, calibrations, image annotations, radar point clouds, the truth's
  3-D boxes, poses and transforms, the ego-motion estimate beside the true ego motion), streamed in log-time
  order from the drive's clock;
* :mod:`harness.export.video`: ``rvd show DRIVE``, cameras A and B side by side with the boxes and the radar
  drawn, as an MP4 (or GIF) or one frame as a PNG; the report's preview is made by the same code;
* :mod:`harness.export.kitti`: ``rvd export DATASET --format kitti``, a dataset's splits in the KITTI object
  layout with the radar channels beside the images.

Shared parts: :mod:`harness.export.poses` (the truth's poses at any instant, quaternions),
:mod:`harness.export.overlays` (every box drawn on a camera frame, in that camera's pixels),
:mod:`harness.export.drawing` (colours and drawing, one set for the MCAP's annotations and the video) and
:mod:`harness.export.options` (the commands' shared arguments: time range, output file, overlay inputs).
"""
