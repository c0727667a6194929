"""Looking at data: contact sheets (`preview`), dataset tables (`stats`), the part review page (`review`);
`charts`: the matplotlib helper every chart (stats, learning curves) is drawn with."""
