"""The recorder's bounds (`dmarl_bringup.record.BagRecorder`): a message larger than any node of the run sends is
counted, never written, and a recording that would eat the space its run's results need stops there, with its bag
closed whole (rosbags opens it)."""

from dmarl_bringup.record import BagRecorder
from dmarl_msgs_py import qos


def test_an_oversized_message_is_counted_not_recorded_and_a_full_disk_stops_the_bag_whole(tmp_path):
    from rosbags.rosbag2 import Reader

    bag = BagRecorder(tmp_path / "bag", max_message_bytes=1000)
    bag.add_channel("/status", "std_msgs/msg/String", qos.MAP, "")
    small = bytes([0, 1, 0, 0, 6, 0, 0, 0]) + b"hello\x00"  # a CDR std_msgs/String
    for i in range(100):
        assert bag.write("/status", small, 1_000 + i)
    assert not bag.write("/status", small + bytes(2000), 2_000)  # 10 MB grids from an outsider go nowhere
    assert bag.refused == {"/status": 1} and bag.count == 100 and not bag.cut
    bag.reserve_bytes = 1 << 62  # the disk is (as good as) full from here: the next check stops the recording
    while bag.write("/status", small, 3_000):
        pass
    assert bag.count == 128 and "less than" in bag.cut and "kept for the run's results" in bag.cut
    assert not bag.write("/status", small, 4_000)
    assert bag.close() == tmp_path / "bag"  # closed whole, metadata.yaml beside it
    with Reader(tmp_path / "bag") as reader:
        assert reader.message_count == 128
