"""The live ingest's bounded queue and receive thread: a full queue drops and counts, never blocks
the receive thread, and hands on the records it took in order."""

import threading
import time

from hydrotwin.adapters.runtime.pipeline import ReceiveThread, RecordQueue


def test_record_queue_bound_order_and_timeout():
    q = RecordQueue(3)
    assert [q.offer(i) for i in range(5)] == [True, True, True, False, False]
    assert q.qsize() == 3 and not q.empty()
    assert q.drain(2) == [0, 1] and q.drain() == [2] and q.empty()
    t0 = time.monotonic()
    assert q.get(0.05) is None and time.monotonic() - t0 >= 0.04
    assert q.offer("x") and q.get(0.05) == "x"


def test_receive_thread_drops_what_a_full_queue_cannot_take():
    """Ten records into a queue of four that nobody reads: four kept in order, six dropped and
    counted, every record seen by the recorder, and the thread never blocked."""
    records = list(range(10))
    done = threading.Event()

    def recv(timeout_s):
        if records:
            return records.pop(0)
        done.set()
        time.sleep(min(timeout_s, 0.01))
        return None

    seen = []
    q = RecordQueue(4)
    th = ReceiveThread("test", recv, q, "zenoh", on_record=seen.append)
    th.start()
    assert done.wait(5)
    th.stop_flag.set()
    th.join(5)
    assert not th.is_alive()
    assert th.received == 10 and th.dropped == 6 and seen == list(range(10))
    assert q.drain() == [("zenoh", i) for i in range(4)]
