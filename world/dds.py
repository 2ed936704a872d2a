"""The DDS end of a world process (Cyclone DDS's Python binding, ROS 2's default QoS: reliable,
keep last 10, topics under rt/): one reader with a wait set on it, and writers."""


def endpoints(domain, read, writes):
    """A participant on `domain`; `read` = (topic, type) becomes a reader with a wait set on its
    samples; each (topic, type) of `writes` a writer (None stays None). Returns
    (participant, reader, waitset, [writers])."""
    from cyclonedds.core import InstanceState, Policy, Qos, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    participant = DomainParticipant(domain)
    qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10))

    def topic(name, kind):
        return Topic(participant, "rt" + name, kind)

    reader = DataReader(participant, topic(*read), qos=qos)
    waitset = WaitSet(participant)
    waitset.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
    writers = [w and DataWriter(participant, topic(*w), qos=qos) for w in writes]
    return participant, reader, waitset, writers
