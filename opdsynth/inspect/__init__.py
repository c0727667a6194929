"""Looking at data: contact sheets (`preview`), dataset tables (`stats`), the part review page (`review`)."""
