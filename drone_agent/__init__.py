"""The drone agent: perception, navigation, mapping and the runtime that runs them on one drone."""
