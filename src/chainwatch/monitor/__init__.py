"""The live monitor: chainwatch run on a conveyor's samples as they arrive, its alarms kept in
an alarm store (:mod:`.store`) and published from its outbox."""
