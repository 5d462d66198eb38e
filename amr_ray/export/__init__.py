"""Taking a trial's products elsewhere: torch export (`amr-ray export`) and videos
(`amr-ray render`, the dashboard's Agents tab).

torch and the video libraries are imported inside these modules only, never by the learner,
the service or the dashboard's start-up.
"""
